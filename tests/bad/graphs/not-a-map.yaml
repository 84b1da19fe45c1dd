# A list where the graph's map belongs.
# expect: {file}:3:1: a graph file is a map with `name`, `source` and `nodes`, not a list
- {id: finite, plugin: filter.finite}
- {id: crop, plugin: filter.passthrough}
