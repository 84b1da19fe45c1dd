# An `on_error` policy that does not exist.
# expect: {file}:7:51: node `finite`: field `on_error`: `on_error` must be `fail` or `skip_frame`
flow: 1
name: bad
source: {plugin: sim.binpick, params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite, on_error: retry}
