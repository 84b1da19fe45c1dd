# A learner with no train source: a missing model cannot be made.
flow: 1
name: untrainable
source: {plugin: test.frames, params: {frames: 2}}
nodes:
  - {id: learner, plugin: test.learn}
