# A source without a plugin.
# expect: {file}:5:9: field `plugin`: `source` needs a `plugin`
flow: 1
name: bad
source: {params: {scenes: 1}}
nodes:
  - {id: finite, plugin: filter.finite}
