# A source plugin in the nodes.
# expect: {file}:8:24: node `more`: field `plugin`: `sim.lidar` is a source, not a node plugin
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: more, plugin: sim.lidar}
