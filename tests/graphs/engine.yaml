# Engine test graph: test helpers only.
flow: 1
name: engine
seed: 7
source: {plugin: test.frames, params: {frames: 10, points: 50, per_sequence: 4}}
nodes:
  - {id: jitter, plugin: test.jitter, params: {amount_m: 0.01}}
  - {id: pass,   plugin: test.pass}
  - {id: split,  plugin: test.split, params: {chunk: 7}}
  - {id: join,   plugin: test.join, in: {cloud: jitter, objects: split.objects}}
  - {id: count,  plugin: test.count, in: pass}
