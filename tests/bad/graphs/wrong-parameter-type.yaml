# A count written as a word.
# expect: {file}:8:78: node `objects` (cluster.dbscan): field `min_points`: expected integer, got a string "forty"
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: objects, plugin: cluster.dbscan, params: {eps_m: 0.008, min_points: forty}}
