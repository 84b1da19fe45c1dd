# `param` for `params` in the source.
# expect: {file}:6:31: node `source`: field `param`: unknown key `param`
# expect: did you mean `params`?
flow: 1
name: bad
source: {plugin: sim.binpick, param: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
