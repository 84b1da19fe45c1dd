# `borders` for `border`.
# expect: {file}:9:82: node `objects` (cluster.dbscan): field `borders`: unknown parameter `borders`
# expect: did you mean `border`?
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: objects, plugin: cluster.dbscan, params: {eps_m: 0.008, min_points: 40, borders: exclude}}
