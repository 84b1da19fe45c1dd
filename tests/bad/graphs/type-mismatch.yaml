# Objects fed to an input that takes a cloud.
# expect: {file}:9:48: node `crop` (filter.passthrough): field `in`: type mismatch on edge `objects.objects` → `crop.cloud`: the output is Objects but the input takes Cloud
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: objects, plugin: cluster.dbscan, params: {eps_m: 0.008, min_points: 40}}
  - {id: crop, plugin: filter.passthrough, in: objects, params: {z: [0.3, 0.5]}}
