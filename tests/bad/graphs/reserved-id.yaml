# A node named like the source.
# expect: {file}:7:10: node `source`: field `id`: `source` is reserved for the graph's source
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: source, plugin: filter.finite}
