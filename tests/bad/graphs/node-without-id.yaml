# A node without an id.
# expect: {file}:8:5: field `id`: node 2 has no `id`
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {plugin: filter.passthrough, params: {z: [0.3, 0.5]}}
