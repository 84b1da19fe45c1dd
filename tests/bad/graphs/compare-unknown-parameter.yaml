# command: compare
# A variant's parameter the swapped-in plugin does not have (`centers` for `centres`).
# expect: {file}:19:82: node `classify` (classify.rbf): field `centers`: unknown parameter `centers`
# expect: did you mean `centres`?
flow: 1
name: bad
seed: 7
classes: [box, cylinder, sphere]
source: {plugin: sim.primitives, params: {frames: 1}}
train: {plugin: sim.primitives, params: {frames: 3}}
nodes:
  - {id: whole, plugin: cluster.whole}
  - {id: projection, plugin: describe.projection}
  - {id: classify, plugin: classify.mlp, params: {features: [projection], hidden: 15}}
compare:
  trials: 1
  variants:
    mlp: {node: classify, plugin: classify.mlp, params: {features: [projection]}}
    rbf: {node: classify, plugin: classify.rbf, params: {features: [projection], centers: 20}}
