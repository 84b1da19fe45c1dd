# Objects through the result writer (test helpers make the objects).
flow: 1
name: results
seed: 3
classes: [a, b]
source: {plugin: test.frames, params: {frames: 3, points: 25, per_sequence: 2}}
nodes:
  - {id: split, plugin: test.split, params: {chunk: 10}}
  - {id: out, plugin: io.results, params: {dir: out/results}}
