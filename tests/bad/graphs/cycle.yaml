# Two nodes that feed each other.
# expect: {file}:9:10: node `b` (filter.voxel_grid): field `in`: the graph has a cycle through node `b`
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: a, plugin: filter.passthrough, in: b, params: {z: [0.3, 0.5]}}
  - {id: b, plugin: filter.voxel_grid, in: a, params: {leaf_m: 0.004}}
