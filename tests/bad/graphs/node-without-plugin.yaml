# A node without a plugin.
# expect: {file}:8:5: node `crop`: field `plugin`: missing `plugin`
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: crop, params: {z: [0.3, 0.5]}}
