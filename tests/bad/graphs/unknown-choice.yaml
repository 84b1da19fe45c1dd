# A value outside a parameter's choices.
# expect: {file}:8:90: node `objects` (cluster.dbscan): field `border`: expected one of `first`, `exclude`, got "last"
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: objects, plugin: cluster.dbscan, params: {eps_m: 0.008, min_points: 40, border: last}}
