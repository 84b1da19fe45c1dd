flow: 1
name: fails
source: {plugin: test.frames, params: {frames: 6}}
nodes:
  - {id: boom, plugin: test.fail, params: {at_frame: 3}}
