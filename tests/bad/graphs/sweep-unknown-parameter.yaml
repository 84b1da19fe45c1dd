# command: sweep
# A grid over a parameter the node does not have.
# expect: {file}:13:5: node `objects` (cluster.dbscan): field `epsilon`: unknown parameter `epsilon`
# expect: did you mean `eps_m`?
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: objects, plugin: cluster.dbscan, params: {eps_m: 0.008, min_points: 40}}
sweep:
  grid:
    objects.epsilon: [0.008, 0.01]
