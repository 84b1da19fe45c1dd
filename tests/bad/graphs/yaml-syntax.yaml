# A flow map left open: YAML syntax error.
# expect: {file}:6:1: YAML syntax error: while parsing a flow mapping, did not find expected ',' or '}'
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}
nodes:
  - {id: finite, plugin: filter.finite}
