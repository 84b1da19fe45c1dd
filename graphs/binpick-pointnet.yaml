# Bin picking with PointNet instead of descriptors + forest: the same segmentation as
# graphs/binpick.yaml (finite → crop → RANSAC floor → region growing), then each part's
# points go straight to PointNet with the bin-picking study's 400 points per part, centred
# and scaled to the unit sphere. Two changes to its recipe: each part is turned into its
# principal axes first (`align: pca`; the rotation augmentation off, as it would undo
# that), and training parts are partly hidden behind a random plane (`occlude: 0.5`: up to
# half the points), as parts under others are seen. On the 30 test scenes they take the
# classification accuracy from 0.796 to 0.828 and the recognition accuracy from 0.704 to
# 0.732 (docs/performance.md, "Deep classifiers"). Boxes, scores and results as in
# binpick.yaml.
# A fresh clone trains the network first on the `train` scenes; on 2 cores this is the
# slow part (see docs/performance.md: "Deep classifiers"); `--set classify.epochs=N`
# trades accuracy for time. `graphs/compare-binpick.yaml` puts it next to the forest.
flow: 1
name: binpick-pointnet
seed: 7
classes: [tee, elbow, straight, threaded]
source: {plugin: sim.binpick, params: {scenes: 30, stacking: mixed}}
train: {plugin: sim.binpick, params: {scenes: 180, stacking: mixed}}
nodes:
  - {id: finite,   plugin: filter.finite}
  - {id: crop,     plugin: filter.passthrough, params: {x: [-0.14, 0.14], y: [-0.092, 0.092]}}
  - {id: floor,    plugin: segment.ransac_plane, params: {threshold_m: 0.004, axis: [0, 0, 1], max_angle_deg: 10}}
  - {id: objects,  plugin: cluster.region_growing, in: floor.rest, params: {radius_m: 0.008, smoothness_deg: 15, curvature_threshold: 1.0, normals_k: 20, min_size: 60, small_regions: isolated}}
  - {id: classify, plugin: classify.pointnet, params: {points: 400, align: pca, augment: {rotate: false, occlude: 0.5}, width: 0.5, epochs: 40}}
  - {id: boxes,    plugin: describe.obb}
  - {id: recognition,  plugin: evaluate.recognition}
  - {id: segmentation, plugin: evaluate.segmentation}
  - {id: box_scores,   plugin: evaluate.boxes}
  - {id: out,      plugin: io.results, params: {dir: out/binpick-pointnet}}
