# The prism's plane input left unconnected.
# expect: {file}:9:5: node `above` (segment.prism): field `in`: required input `plane` (Cloud) is not connected
flow: 1
name: bad
source: {plugin: sim.tabletop, params: {frames: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: table, plugin: segment.ransac_plane, params: {threshold_m: 0.006}}
  - {id: above, plugin: segment.prism, in: {cloud: finite}}
