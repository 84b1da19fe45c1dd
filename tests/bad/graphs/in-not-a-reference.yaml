# `in` as a list.
# expect: {file}:8:48: node `crop`: field `in`: `in` must be `node`, `node.port` or a map of input ports to outputs, not a list
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: crop, plugin: filter.passthrough, in: [finite], params: {z: [0.3, 0.5]}}
