# A file-format version this flow does not read.
# expect: {file}:3:7: field `flow`: unsupported file-format version 2; this flow reads version 1
flow: 2
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
