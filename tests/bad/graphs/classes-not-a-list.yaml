# `classes` as one string instead of a list.
# expect: {file}:5:10: field `classes`: `classes` must be a list of strings
flow: 1
name: bad
classes: tee elbow straight
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
