# Two nodes with one id.
# expect: {file}:9:10: node `crop` (filter.voxel_grid): field `id`: duplicate node id `crop`
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: crop, plugin: filter.passthrough, params: {z: [0.3, 0.5]}}
  - {id: crop, plugin: filter.voxel_grid, params: {leaf_m: 0.004}}
