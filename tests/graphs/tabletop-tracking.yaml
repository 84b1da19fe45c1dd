# Pose tracking on simulated table-top sequences: object 0 moves along all six axes at
# once (`motion: free`); the table is cut away (RANSAC plane, prism), the objects above
# it clustered, and `track.particle_filter` follows the object nearest the image centre
# from its first detection, each estimate refined by ICP and the reference grown by the
# faces that turn into view; `evaluate.tracking` scores the tracked motion against the
# true trajectory per axis. Used by the ignored release test
# `track::tests::tabletop_pose_tracking_meets_the_issue_target` (plugins), which also
# runs each single-axis motion and sets the moving object's class (`moving_class`), and
# by the study `track::tests::tabletop_tracking_sweep`.
flow: 1
name: tabletop-tracking
seed: 7
classes: [box, cup, can, ball, teddy]
source: {plugin: sim.tabletop, params: {frames: 120, sequence_length: 60, motion: free}}
nodes:
  - {id: finite,   plugin: filter.finite}
  - {id: voxel,    plugin: filter.voxel_grid, params: {leaf_m: 0.004}}
  - {id: table,    plugin: segment.ransac_plane, params: {threshold_m: 0.006}}
  - {id: above,    plugin: segment.prism, in: {cloud: voxel, plane: table.plane}, params: {height_min_m: 0.008, height_max_m: 0.4}}
  - {id: objects,  plugin: cluster.euclidean, params: {tolerance_m: 0.012, min_size: 30}}
  - {id: track,    plugin: track.particle_filter, params: {select: central, refine_iterations: 10, grow_reference: true}}
  - {id: tracking, plugin: evaluate.tracking, params: {pose: relative}}
