# `flow sweep graphs/binpick-clustering.yaml`: the bin-picking study's Table 3 —
# Euclidean clustering against DBSCAN at (eps, min_points) = (8 mm, 40), (10 mm, 50) and
# (12 mm, 60), on the three stacking conditions (separated, piled, arbitrary: 10 scenes
# each), scored by clustering accuracy (the share of true parts recovered as exactly one
# cluster; `evaluate.segmentation`). Both clusterers run side by side on the same floor-free
# cloud of every frame; the Euclidean clustering takes eps as its tolerance and
# min_points as its smallest cluster. Region growing (PCL's RegionGrowing, smoothness 15°,
# neighbours within eps, normals from 20 neighbours, rough parts apart from the regions kept
# too), the clusterer of graphs/binpick.yaml,
# runs beside them with the same eps and smallest region. No training: it runs in seconds.
# The study's published figures are not in this repository (shared/ holds no copy of the
# paper), so the table shows ours only; put theirs next to it when you have them.
flow: 1
name: binpick-clustering
seed: 7
classes: [tee, elbow, straight, threaded]
source: {plugin: sim.binpick, params: {scenes: 30, stacking: mixed}}
nodes:
  - {id: finite,    plugin: filter.finite}
  - {id: crop,      plugin: filter.passthrough, params: {x: [-0.14, 0.14], y: [-0.092, 0.092]}}
  - {id: floor,     plugin: segment.ransac_plane, params: {threshold_m: 0.004, axis: [0, 0, 1], max_angle_deg: 10}}
  - {id: dbscan,    plugin: cluster.dbscan, in: floor.rest, params: {eps_m: 0.008, min_points: 40}}
  - {id: euclidean, plugin: cluster.euclidean, in: floor.rest, params: {tolerance_m: 0.008, min_size: 40}}
  - {id: growing,   plugin: cluster.region_growing, in: floor.rest, params: {radius_m: 0.008, min_size: 40, smoothness_deg: 15, curvature_threshold: 1.0, normals_k: 20, small_regions: isolated}}
  - {id: seg_dbscan,    plugin: evaluate.segmentation, in: dbscan}
  - {id: seg_euclidean, plugin: evaluate.segmentation, in: euclidean}
  - {id: seg_growing,   plugin: evaluate.segmentation, in: growing}
sweep:
  zip: true
  grid:
    dbscan.eps_m: [0.008, 0.01, 0.012]
    dbscan.min_points: [40, 50, 60]
    euclidean.tolerance_m: [0.008, 0.01, 0.012]
    euclidean.min_size: [40, 50, 60]
    growing.radius_m: [0.008, 0.01, 0.012]
    growing.min_size: [40, 50, 60]
  columns:
    EC separated: seg_euclidean.by_condition.separated.clustering_accuracy
    EC piled: seg_euclidean.by_condition.piled.clustering_accuracy
    EC arbitrary: seg_euclidean.by_condition.arbitrary.clustering_accuracy
    DBSCAN separated: seg_dbscan.by_condition.separated.clustering_accuracy
    DBSCAN piled: seg_dbscan.by_condition.piled.clustering_accuracy
    DBSCAN arbitrary: seg_dbscan.by_condition.arbitrary.clustering_accuracy
    RG separated: seg_growing.by_condition.separated.clustering_accuracy
    RG piled: seg_growing.by_condition.piled.clustering_accuracy
    RG arbitrary: seg_growing.by_condition.arbitrary.clustering_accuracy
