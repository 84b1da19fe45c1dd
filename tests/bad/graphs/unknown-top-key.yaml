# `seeds` for `seed`.
# expect: {file}:6:1: field `seeds`: unknown key `seeds`
# expect: did you mean `seed`?
flow: 1
name: bad
seeds: 7
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
