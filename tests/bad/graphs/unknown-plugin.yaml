# A misspelt plugin.
# expect: {file}:9:24: node `crop`: field `plugin`: unknown plugin `filter.passtrough`
# expect: did you mean `filter.passthrough`?
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: crop, plugin: filter.passtrough, params: {z: [0.3, 0.5]}}
