# `input` for `in`.
# expect: {file}:8:44: node `crop`: field `input`: unknown key `input`
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: crop, plugin: filter.passthrough, input: finite, params: {z: [0.3, 0.5]}}
