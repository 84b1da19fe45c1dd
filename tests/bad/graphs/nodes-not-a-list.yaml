# `nodes` as a map.
# expect: {file}:6:8: field `nodes`: `nodes` must be a list, not a map
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes: {finite: filter.finite}
