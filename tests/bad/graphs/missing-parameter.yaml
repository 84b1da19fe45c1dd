# DBSCAN without its radius.
# expect: {file}:8:51: node `objects` (cluster.dbscan): field `eps_m`: missing parameter `eps_m` (number or one of auto)
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: objects, plugin: cluster.dbscan, params: {min_points: 40}}
