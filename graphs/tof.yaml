# A table-top time-of-flight camera: the objects on a table, recognised and boxed.
# Frames come from the built-in table-top simulator (224 × 171 ToF camera 0.4–0.7 m from
# a table with boxes, cups, cans, balls and teddies); for recorded frames: --input DIR.
# Stages: invalid returns dropped, a 4 mm voxel grid, the table found by RANSAC, the
# points above it kept by a polygonal prism (PCL's ExtractPolygonalPrismData), Euclidean
# clusters, normals and OUR-CVFH per object (one descriptor per stable region and
# reference frame), a descriptor database of training views (nearest neighbours by
# chi-square over every region, trained the first time on other scenes), PCA boxes, then
# the object nearest the image centre followed by PCL's KLD particle filter from its
# first detection (object 0 moves: `motion: free`), each estimate refined by ICP and the
# reference grown by the faces that turn into view, and the scores. On these 20 frames:
# clustering accuracy 1.0, classification 0.625 (VFH in place of OUR-CVFH: 0.775 — swap
# `cvfh` for `describe.vfh` and `features: [vfh]` to compare), tracked pose RMSE
# 0.2–0.9 mm and 1.7–3.9° per axis (PCL's filter alone: 1.2–1.3 mm, 2.1–4.1°).
flow: 1
name: tof
seed: 7
classes: [box, cup, can, ball, teddy]
source: {plugin: sim.tabletop, params: {frames: 20, sequence_length: 10, motion: free}}
train: {plugin: sim.tabletop, params: {frames: 100, sequence_length: 5}}
nodes:
  - {id: finite,   plugin: filter.finite}
  - {id: voxel,    plugin: filter.voxel_grid, params: {leaf_m: 0.004}}
  - {id: table,    plugin: segment.ransac_plane, params: {threshold_m: 0.006}}
  - {id: above,    plugin: segment.prism, in: {cloud: voxel, plane: table.plane}, params: {height_min_m: 0.008, height_max_m: 0.4}}
  - {id: objects,  plugin: cluster.euclidean, params: {tolerance_m: 0.012, min_size: 30}}
  - {id: normals,  plugin: describe.normals, params: {k: 20, orient: viewpoint}}
  - {id: cvfh,     plugin: describe.our_cvfh, params: {leaf_size_m: 0.004}}
  - {id: classify, plugin: classify.knn_database, params: {features: [our_cvfh], metric: chi_square, k: 3}}
  - {id: boxes,    plugin: describe.obb}
  - {id: track,    plugin: track.particle_filter, in: objects, params: {select: central, reference_voxel_m: 0.004, refine_iterations: 10, grow_reference: true}}
  - {id: recognition,  plugin: evaluate.recognition, in: boxes}
  - {id: segmentation, plugin: evaluate.segmentation, in: boxes}
  - {id: box_scores,   plugin: evaluate.boxes, in: boxes}
  - {id: tracking,     plugin: evaluate.tracking, in: track, params: {pose: relative}}
  - {id: out,      plugin: io.results, in: boxes, params: {dir: out/tof}}
