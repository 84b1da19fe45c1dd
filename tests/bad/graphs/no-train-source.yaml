# command: run
# A learner without a model file, in a graph without a `train` source to fit it on.
# expect: {file}: the graph has no `train` source to train node `classify` from; add `train: {plugin: ..., params: {...}}` or give the node a model file
flow: 1
name: bad-no-train
seed: 7
classes: [box, cylinder, sphere]
source: {plugin: sim.primitives, params: {frames: 1}}
nodes:
  - {id: whole, plugin: cluster.whole}
  - {id: projection, plugin: describe.projection}
  - {id: classify, plugin: classify.mlp, params: {features: [projection], hidden: 15}}
