# A named input the plugin does not have.
# expect: {file}:8:49: node `crop` (filter.passthrough): field `in`: `filter.passthrough` has no input `clouds`
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: crop, plugin: filter.passthrough, in: {clouds: finite}, params: {z: [0.3, 0.5]}}
