# command: compare
# A variant that swaps a node the graph does not have.
# expect: {file}:19:17: field `node`: variant `rbf` swaps node `clasify`, which the graph does not have
# expect: did you mean `classify`?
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
    rbf: {node: clasify, plugin: classify.rbf, params: {features: [projection]}}
