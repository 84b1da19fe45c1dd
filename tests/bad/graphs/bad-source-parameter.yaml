# A simulator parameter out of its range.
# expect: {file}:5:48: node `source` (sim.binpick): field `scenes`: -1 is below the minimum 1
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: -1}}
nodes:
  - {id: finite, plugin: filter.finite}
