# Many small frames through copying, splitting and stateful nodes, to watch memory over
# a long run (`tests/reliability.rs`).
flow: 1
name: soak
seed: 5
source: {plugin: test.frames, params: {frames: 2000, points: 2000, per_sequence: 250}}
nodes:
  - {id: jitter, plugin: test.jitter, params: {amount_m: 0.01}}
  - {id: split, plugin: test.split, params: {chunk: 50}}
  - {id: join, plugin: test.join, in: {cloud: split.rest, objects: split.objects}}
  - {id: count, plugin: test.count, in: jitter}
