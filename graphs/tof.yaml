# A table-top time-of-flight camera: the objects on a table, recognised and boxed.
# Frames come from the built-in table-top simulator (224 × 171 ToF camera 0.4–0.7 m from
# a table with boxes, cups, cans, balls and teddies); for recorded frames: --input DIR.
# Stages: invalid returns dropped, a 4 mm voxel grid, the table found by RANSAC, the
# points above it kept by a polygonal prism (PCL's ExtractPolygonalPrismData), Euclidean
# clusters, normals and VFH per object, a descriptor database of training views (nearest
# neighbours by chi-square, trained the first time on other scenes), PCA boxes, scores.
# Not yet: OUR-CVFH and the particle-filter tracker of issue 9.
flow: 1
name: tof
seed: 7
classes: [box, cup, can, ball, teddy]
source: {plugin: sim.tabletop, params: {frames: 20, sequence_length: 5}}
train: {plugin: sim.tabletop, params: {frames: 100, sequence_length: 5}}
nodes:
  - {id: finite,   plugin: filter.finite}
  - {id: voxel,    plugin: filter.voxel_grid, params: {leaf_m: 0.004}}
  - {id: table,    plugin: segment.ransac_plane, params: {threshold_m: 0.006}}
  - {id: above,    plugin: segment.prism, in: {cloud: voxel, plane: table.plane}, params: {height_min_m: 0.008, height_max_m: 0.4}}
  - {id: objects,  plugin: cluster.euclidean, params: {tolerance_m: 0.012, min_size: 30}}
  - {id: normals,  plugin: describe.normals, params: {k: 20, orient: viewpoint}}
  - {id: vfh,      plugin: describe.vfh}
  - {id: classify, plugin: classify.knn_database, params: {features: [vfh], metric: chi_square, k: 3}}
  - {id: boxes,    plugin: describe.obb}
  - {id: recognition,  plugin: evaluate.recognition}
  - {id: segmentation, plugin: evaluate.segmentation}
  - {id: box_scores,   plugin: evaluate.boxes}
  - {id: out,      plugin: io.results, params: {dir: out/tof}}
