# `in` names an output the node does not have.
# expect: {file}:9:47: node `objects` (cluster.dbscan): field `in`: node `floor` has no output `remaining`
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: floor, plugin: segment.ransac_plane, params: {threshold_m: 0.004}}
  - {id: objects, plugin: cluster.dbscan, in: floor.remaining, params: {eps_m: 0.008, min_points: 40}}
