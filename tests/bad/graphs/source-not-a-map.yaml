# The source as a bare plugin name.
# expect: {file}:5:9: field `source`: `source` must be a map `{plugin: NAME, params: {...}}`, not a string
flow: 1
name: bad
source: sim.binpick
nodes:
  - {id: finite, plugin: filter.finite}
