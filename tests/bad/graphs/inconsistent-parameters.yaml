# A crop range with min > max (each value is fine alone; the plugin checks the pair).
# expect: {file}:8:53: node `crop` (filter.passthrough): field `z`: range [0.5, 0.3] has min > max
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: crop, plugin: filter.passthrough, params: {z: [0.5, 0.3]}}
