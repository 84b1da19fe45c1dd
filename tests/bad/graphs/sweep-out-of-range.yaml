# command: sweep
# A grid value out of the parameter's range: checked before the first point runs.
# expect: {file}:12:30: node `objects` (cluster.dbscan): field `min_points`: 0 is below the minimum 1
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: objects, plugin: cluster.dbscan, params: {eps_m: 0.008, min_points: 40}}
sweep:
  grid:
    objects.min_points: [40, 0]
