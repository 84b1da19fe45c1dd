# Bin picking with a time-of-flight camera 42 cm above a bin of pipe fittings
# (224 × 171 pixels, organized clouds in metres, camera frame: x right, y down, z forward).
# Frames come from the built-in simulator; for recorded scans:
#   flow run graphs/binpick.yaml --input ../shared/data/sample/binpick --truth ../shared/data/sample/binpick_gt
# Stages: invalid returns dropped, crop to the bin's inside, the floor removed by an
# axis-constrained RANSAC plane, the parts split by region growing (PCL's RegionGrowing:
# neighbours within 8 mm whose normals turn by less than 15°, regions of 60 points or more,
# and the rough parts that grow only small regions — threads — kept when apart from the rest;
# on the simulator it recovers more parts than DBSCAN at the study's 8 mm / 40, which finds
# too few 8 mm neighbours on this camera's sparser parts and joins touching ones — see
# docs/performance.md, "Classifiers"), normals oriented to the camera, VFH and ESF per part, a
# random forest on VFH + ESF, a PCA box per part, the scores against the ground truth,
# results written per frame.
# On a fresh clone `flow run` trains the forest first on the `train` scenes (other
# scenes than the test ones: each source draws its own) and keeps it under models/.
flow: 1
name: binpick
seed: 7
classes: [tee, elbow, straight, threaded]
source: {plugin: sim.binpick, params: {scenes: 30, stacking: mixed}}
train: {plugin: sim.binpick, params: {scenes: 180, stacking: mixed}}
nodes:
  - {id: finite,   plugin: filter.finite}
  - {id: crop,     plugin: filter.passthrough, params: {x: [-0.14, 0.14], y: [-0.092, 0.092]}}
  - {id: floor,    plugin: segment.ransac_plane, params: {threshold_m: 0.004, axis: [0, 0, 1], max_angle_deg: 10}}
  - {id: objects,  plugin: cluster.region_growing, in: floor.rest, params: {radius_m: 0.008, smoothness_deg: 15, curvature_threshold: 1.0, normals_k: 20, min_size: 60, small_regions: isolated}}
  - {id: normals,  plugin: describe.normals, params: {k: 20, orient: viewpoint}}
  - {id: vfh,      plugin: describe.vfh}
  - {id: esf,      plugin: describe.esf}
  - {id: classify, plugin: classify.random_forest, params: {features: [vfh, esf], n_trees: 100}}
  - {id: boxes,    plugin: describe.obb}
  - {id: recognition,  plugin: evaluate.recognition}
  - {id: segmentation, plugin: evaluate.segmentation}
  - {id: box_scores,   plugin: evaluate.boxes}
  - {id: out,      plugin: io.results, params: {dir: out/binpick}}
