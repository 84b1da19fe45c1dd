# A node plugin as the source.
# expect: {file}:5:18: node `source`: field `plugin`: `filter.finite` is a node plugin, not a source
flow: 1
name: bad
source: {plugin: filter.finite}
nodes:
  - {id: crop, plugin: filter.passthrough, params: {z: [0.3, 0.5]}}
