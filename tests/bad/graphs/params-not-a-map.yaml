# Parameters as a list.
# expect: {file}:8:51: node `objects` (cluster.dbscan): field `params`: `params` must be a map of parameter names to values, not a list
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: objects, plugin: cluster.dbscan, params: [0.008, 40]}
