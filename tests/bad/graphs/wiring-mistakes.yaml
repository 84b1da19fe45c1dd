# Wiring mistakes in one file: an unknown port, an input left unconnected, a cycle.
# errors: 3
# expect: {file}:11:36: node `a` (test.pass): field `in`: node `split` has no output `nothing`
# expect: {file}:12:5: node `join` (test.join): field `in`: required input `objects` (Objects) is not connected
# expect: field `in`: the graph has a cycle through node `
flow: 1
name: wiring
source: {plugin: test.frames}
nodes:
  - {id: split, plugin: test.split}
  - {id: a, plugin: test.pass, in: split.nothing}
  - {id: join, plugin: test.join, in: {cloud: split.rest}}
  - {id: x, plugin: test.pass, in: y}
  - {id: y, plugin: test.pass, in: x}
