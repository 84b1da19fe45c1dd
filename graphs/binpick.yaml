# Bin picking with a time-of-flight camera 42 cm above a bin of pipe fittings.
# Stages so far: invalid returns dropped, crop to the bin's inside. Floor removal,
# clustering, descriptors, classification, boxes and scoring join as their plugins land.
flow: 1
name: binpick
seed: 7
classes: [tee, elbow, straight, threaded]
source:
  plugin: io.read
  params:
    path: ../../shared/data/sample/binpick
    truth_dir: ../../shared/data/sample/binpick_gt
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: crop,   plugin: filter.passthrough, params: {x: [-0.14, 0.155], y: [-0.098, 0.098]}}
