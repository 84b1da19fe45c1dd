# The same key twice in one map.
# expect: {file}:5:1: YAML syntax error: duplicate mapping key: name
flow: 1
name: bad
name: worse
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
