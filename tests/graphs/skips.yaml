# A node that fails on one frame, with `on_error: skip_frame`: the frame is dropped
# from the rest of the graph, counted and listed; the other frames go on.
flow: 1
name: skips
source: {plugin: test.frames, params: {frames: 6}}
nodes:
  - {id: boom, plugin: test.fail, params: {at_frame: 3}, on_error: skip_frame}
  - {id: count, plugin: test.count}
