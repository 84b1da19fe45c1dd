# A plugin name that is a list.
# expect: {file}:7:26: node `finite`: field `plugin`: `plugin` must be a string, not a list
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: [filter.finite]}
