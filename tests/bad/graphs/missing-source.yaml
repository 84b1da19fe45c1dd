# No `source`.
# expect: {file}:3:1: field `source`: missing key `source` (where frames come from)
flow: 1
name: bad
nodes:
  - {id: finite, plugin: filter.finite}
