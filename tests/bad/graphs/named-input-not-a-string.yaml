# A named input given a number instead of `node.port`.
# expect: {file}:8:56: node `crop`: field `in`: input `cloud` must name an output (`node` or `node.port`)
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: crop, plugin: filter.passthrough, in: {cloud: 3}, params: {z: [0.3, 0.5]}}
