# A graph using the example crate's own plugin next to built-in ones.
flow: 1
name: scaled
seed: 3
source: {plugin: test.frames, params: {frames: 4, points: 10, side_m: 1.0}}
nodes:
  - {id: scale, plugin: example.scale, params: {factor: 1000.0}}
  - {id: count, plugin: test.count}
