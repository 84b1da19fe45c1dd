# A negative seed.
# expect: {file}:5:7: field `seed`: `seed` must be a non-negative integer, not -7
flow: 1
name: bad
seed: -7
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
