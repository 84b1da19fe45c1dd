# A radius that must be positive.
# expect: {file}:8:52: node `objects` (cluster.dbscan): field `eps_m`: must be a positive number of metres or `auto`
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: objects, plugin: cluster.dbscan, params: {eps_m: -0.008, min_points: 40}}
