# A graph with a learner (`test.learn`) and a train source, for the training path:
# `flow run` trains a missing model first, `flow compare` and `flow sweep` drive it.
flow: 1
name: learn
seed: 3
source: {plugin: test.frames, params: {frames: 4, points: 50}}
train: {plugin: test.frames, params: {frames: 6, points: 20}}
nodes:
  - {id: pass, plugin: test.pass}
  - {id: learner, plugin: test.learn}
