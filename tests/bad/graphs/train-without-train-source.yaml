# command: train
# `flow train` on a graph without a `train` source.
# expect: {file}:6:9: field `train`: the graph has no `train` source to train from
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
