# `in` names a node that does not exist.
# expect: {file}:10:47: node `objects` (cluster.dbscan): field `in`: input `cloud` names unknown node `flor`
# expect: did you mean `floor`?
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: floor, plugin: segment.ransac_plane, params: {threshold_m: 0.004}}
  - {id: objects, plugin: cluster.dbscan, in: flor.rest, params: {eps_m: 0.008, min_points: 40}}
