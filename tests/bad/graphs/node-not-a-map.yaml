# A node written as a bare plugin name.
# expect: {file}:8:5: node 2 must be a map with `id` and `plugin`, not a string
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - filter.passthrough
