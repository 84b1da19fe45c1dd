# `flow compare graphs/compare-binpick.yaml`: the descriptor pipeline of
# graphs/binpick.yaml (VFH + ESF → random forest) against PointNet (the recipe of
# graphs/binpick-pointnet.yaml) on the very same frames, clusters and train/test split;
# every trial retrains both with a new seed.
# Prints median and range over trials, training time, inference time per object and a
# Mann–Whitney U test per score; `--report DIR` adds box plots. PointNet trains for
# minutes per trial on 2 cores: `--trials 2 --set train.scenes=60` for a first look.
flow: 1
name: compare-binpick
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
  - {id: out,      plugin: io.results, params: {dir: out/compare-binpick}}
compare:
  trials: 5
  variants:
    forest: {node: classify, plugin: classify.random_forest, params: {features: [vfh, esf], n_trees: 100}}
    pointnet: {node: classify, plugin: classify.pointnet, params: {points: 400, align: pca, augment: {rotate: false, occlude: 0.5}, width: 0.5, epochs: 40}}
