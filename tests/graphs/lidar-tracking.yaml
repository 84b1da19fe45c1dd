# Tracking on simulated lidar sequences: street crop, ground cut, DBSCAN objects,
# Hungarian tracking, CLEAR MOT scores. Used by the ignored release test
# `track::tests::lidar_tracking_meets_the_issue_target` (plugins): 30 sequences of 20
# frames. DBSCAN at 1.5 m, not 0.9 m: at 0.9 m vehicles seen past occluders break into
# pieces that swap ids (0.95 switches per 100 track-frames over 6 seeds, MOTA 0.81; at
# 1.5 m 0.83 and 0.87, docs/performance.md).
flow: 1
name: lidar-tracking
seed: 7
source: {plugin: sim.lidar, params: {frames: 600, sequence_length: 20, rate_hz: 10}}
nodes:
  # Sensor frame: x forward, y left, z up, the ground 1.8 m below; buildings beyond |y| ≈ 13.
  - {id: street, plugin: filter.passthrough, params: {x: [-60, 60], y: [-13, 16.5], z: [-1.6, 3]}}
  - {id: objects, plugin: cluster.dbscan, params: {eps_m: 1.5, min_points: 8}}
  - {id: track, plugin: track.hungarian, params: {dt_s: 0.1, max_speed_kmh: 140, max_missed: 10, w_points: 3}}
  - {id: tracking, plugin: evaluate.tracking, params: {min_truth_points: 8}}
