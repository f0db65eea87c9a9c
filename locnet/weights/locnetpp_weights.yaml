data:
  min_points: 100
  on_bad_frame: error
  min_range: 0.5
  max_range: 100.0
  topic: null
  frame_period: 0.1
sim:
  route: town
  world: town
  sensor: hdl64
  session: 0
  seed: 0
  frame_spacing: 0.0
  lateral_offset: 0.3
odometry:
  voxel_size: 1.0
  max_points_per_voxel: 20
  initial_threshold: 2.0
  min_motion_th: 0.1
  deskew: true
  stamp_gap_factor: 1.5
  min_horizontal_constraint: 0.02
  max_speed: 50.0
  max_acceleration: 50.0
  max_rotation_rate_deg: 180.0
  match_distance: 1.0
  max_unmatched_fraction: 0.5
  rescue: true
  rescue_unmatched_fraction: 0.35
  rescue_yaw_step_deg: 5.0
  rescue_yaw_steps: 3
  rescue_min_improvement: 0.05
keyframes:
  distance: 3.0
  rotation_deg: 15.0
  submap_frames: 5
  submap_voxel: 0.5
  submap_max_range: 50.0
representation:
  buckets: 80
  d_min: 0.01
  d_max: 0.41
  z_min: -3.0
  rings: 64
model:
  method: locnet++
  fingerprint_dim: 32
  conv1_channels: 32
  conv2_channels: 32
  hidden: 128
  input_scale: 100.0
  polar_channels: 32
  polar_frequencies: 8
  polar_scale: 0.25
train:
  margin: 12.0
  positive_radius: 3.0
  negative_radius: 20.0
  negatives_per_positive: 2.5
  max_positives: 11000
  epochs: 8
  batch_size: 256
  learning_rate: 0.002
  weight_decay: 1.0e-05
  validation_fraction: 0.1
  seed: 0
  threads: 1
  hard_negatives: 0.5
  augment:
    copies: 1
    range_noise: 0.03
    point_dropout: 0.3
    ring_dropout: 0.1
    sector_probability: 0.5
    sector_max_deg: 60.0
    tilt_deg: 2.0
    height_shift: 0.3
    random_yaw: true
loops:
  exclude_recent_distance: 30.0
  top_k: 5
  max_fingerprint_distance: null
  max_verifications: 3
  min_loop_interval: 3
verification:
  background: false
  yaw_steps: 36
  yaw_hypotheses: 2
  coarse_samples: 2000
  coarse_radius: 2.0
  icp_method: point_to_plane
  icp_iterations: 20
  max_correspondence: 0.5
  normal_radius: 1.5
  ground_threshold: 0.2
  min_fitness: 0.5
  max_rmse: 0.3
  max_odometry_disagreement: 0.05
  odometry_slack: 2.0
  max_loop_offset: 10.0
  stability_shift: 1.5
  stability_yaw_deg: 10.0
  stability_tolerance: 0.2
  stability_tolerance_deg: 1.0
graph:
  odometry_sigma_t: 0.05
  odometry_sigma_r_deg: 0.5
  loop_sigma_t: 0.2
  loop_sigma_r_deg: 1.0
  robust_kernel: cauchy
  robust_k: 15.0
  batch_optimizer: lm
map:
  map_voxel: 0.5
  fingerprint_method: locnet
  weights: null
reloc:
  particles: 2000
  top_k: 1
  observation_sigma: 3.0
  motion_sigma_t: 0.1
  motion_sigma_yaw_deg: 1.0
  initial_sigma: 3.0
  outlier_likelihood: 0.01
  resample_ess: 0.5
  injection_share: 0.25
  min_consistency: 0.02
  max_fingerprint_distance: null
  fingerprint_gate_factor: 2.0
  mode_radius: 8.0
  converged_weight: 0.8
  converged_spread: 2.0
  converged_yaw_spread_deg: 10.0
  min_frames: 5
  heading_search: true
  heading_spread: 8.0
  heading_min_frames: 1
  heading_steps: 36
  heading_hypotheses: 3
  heading_samples: 2000
  heading_radius: 2.0
  heading_min_fitness: 0.45
  heading_margin: 1.5
  icp_voxel: 0.5
  icp_max_correspondence: 1.0
  icp_max_rmse: 0.4
  local_map_radius: 60.0
  local_map_keyframes: 8
  track_voxel: 1.0
  icp_relative_change: 0.0001
  track_min_fitness: 0.5
  track_max_jump: 1.0
  track_fine_correspondence: 0.3
  track_sharpen_iterations: 5
  failures_to_lost: 3
  max_odometry_step: 5.0
  seed: 0
viz:
  rerun: 'off'
  scan_every: 5
  max_scan_points: 20000
  map_voxel: 1.0
  max_map_points: 300000
  max_trajectory_vertices: 1000
  max_particles: 2000
  heading_arrows: 100
eval:
  distances:
  - 2.0
  - 3.0
  - 5.0
  - 10.0
  exclude_window_s: 30.0
  seed: 0
  sequences:
  - '00'
  - '02'
  - '05'
  - '06'
  - 08
  frame_step: 5
  methods:
  - locnet
  - fast-histogram
  - scan-context
  - spin-image
  - esf
  cross_session_sensor: vlp16
  localization_p: 3.0
  worlds:
  - town
  - heldout
