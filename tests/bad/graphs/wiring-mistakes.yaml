# Wiring mistakes: an unknown port, a cycle, an input left unconnected.
flow: 1
name: wiring
source: {plugin: test.frames}
nodes:
  - {id: split, plugin: test.split}
  - {id: a, plugin: test.pass, in: split.nothing}
  - {id: join, plugin: test.join, in: {cloud: split.rest}}
  - {id: x, plugin: test.pass, in: y}
  - {id: y, plugin: test.pass, in: x}
