# No `name`.
# expect: {file}:3:1: field `name`: missing key `name`
flow: 1
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
