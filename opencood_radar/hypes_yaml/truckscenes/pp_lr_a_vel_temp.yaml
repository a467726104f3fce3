# MAN TruckScenes, single-vehicle PointPillars family (paper Sec. 4.9, Table 'truckscenes'), nuScenes-aligned PointPillars settings.
# Variant: PP-LR+A+Vel+Temp (+ radar history frames and the time-lag channel).
# The five files pp_l / pp_lr / pp_lr_a / pp_lr_a_vel / pp_lr_a_vel_temp differ only in the keys the
# variant changes (checked by tests/test_models/test_parts/test_parts_pp_family.py): name, modality.radar,
# model.args.radar_pillar / doppler_mask (radar), model.args.attention (+A),
# radar_pillar.pillar_vfe.use_velocity + use_velocity_mlp (+Vel), radar.history_frames and
# radar_pillar.pillar_vfe.use_time_lag (+Temp) (docs/reproduce.md, "Ablation ladder").
name: truckscenes_pp_lr_a_vel_temp
root_dir: data/truckscenes/train
validate_dir: data/truckscenes/validate
test_dir: data/truckscenes/test
yaml_parser: load_radar_point_pillar_params   # ours (registered into OpenCOOD): also fills the lidar_pillar / radar_pillar grids

modality: &modality
  lidar: true
  radar: true
  camera: false

radar:
  history_frames: 3   # earlier radar scans aggregated with Eq. (2) (0 = current scan only)
  frame_dt: 0.05   # not used by TruckScenesDataset: dt comes from the sweep timestamps
  dynamic_eps: &dynamic_eps 0.5   # m/s, |v_r| > eps marks a dynamic point (Sec. 3.1)

train_params:
  batch_size: 4
  epoches: 30
  eval_freq: 2
  save_freq: 2
  max_cav: 1   # single vehicle

truckscenes:   # TruckScenesDataset options (docs/truckscenes.md); dataroot/version: your MAN TruckScenes copy
  dataroot: null
  version: null
  categories: {vehicle.car: car}
  area_tags: [area.highway, area.city, area.residential, area.rural]
  subsets: {clear: [weather.clear, weather.overcast], fog: [weather.fog]}
  split_fractions: [0.8, 0.1, 0.1]
  split_seed: 0
  split_by: scene
  fog_eval: test

fusion:
  core_method: TruckScenesDataset   # MAN TruckScenes through truckscenes-devkit (docs/truckscenes.md)
  args:
    proj_first: false
    cur_ego_pose_flag: true

preprocess:
  core_method: RadarVoxelPreprocessor
  args:
    voxel_size: &voxel_size [0.2, 0.2, 8.0]
    max_points_per_voxel: 20
    max_voxel_train: 30000
    max_voxel_test: 40000
  cav_lidar_range: &cav_lidar [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]

data_augment: []   # no geometric augmentation: it would distort the Doppler velocities (paper Sec. 4)

postprocess:
  core_method: VoxelPostprocessor
  anchor_args:
    cav_lidar_range: *cav_lidar
    l: 4.63
    w: 1.97
    h: 1.74
    r: [0, 90]
    feature_stride: 4
    num: &anchor_num 2
  target_args:
    pos_threshold: 0.6
    neg_threshold: 0.45
    score_threshold: 0.20
  order: hwl
  max_num: 100
  nms_thresh: 0.15

model:
  core_method: point_pillar_radar
  args:
    voxel_size: *voxel_size
    lidar_range: *cav_lidar
    anchor_number: *anchor_num
    modality: *modality
    lidar_pillar:
      pillar_vfe:
        use_norm: true
        with_distance: false
        use_absolute_xyz: true
        num_filters: [64]
      point_pillar_scatter:
        num_features: 64   # grid_size written by the yaml_parser
    radar_pillar:
      pillar_vfe:
        use_norm: true
        num_filters: [64]
        velocity_scale: 10.0   # m/s, fixed sign-preserving normalisation of v (Sec. 3.2)
        use_velocity: true   # Vel: velocity channels in the PFN input (docs/reproduce.md, Ablation ladder)
        use_velocity_mlp: true
        velocity_hidden_dim: 16
        velocity_embed_dim: 16
        use_time_lag: true
      point_pillar_scatter:
        num_features: 64   # grid_size written by the yaml_parser
    doppler_mask:
      mode: soft
      tau: 8.0   # s/m, steepness of sigma(tau (|v_r| - eps)): static 0.018, 1 m/s mover 0.98
      eps: *dynamic_eps   # m/s, the dataset's dynamic threshold (radar.dynamic_eps)
      reduce: max
      dilation: 3   # max-pool kernel
    attention:
      pre_fusion_gate: {init_gamma: 0.0}
      channel_gate: {reduction: 16, init_gamma: 0.0}
      spatial_attention: {kernel_size: 7, norm: bn, init_gamma: 0.0}
    base_bev_backbone:
      layer_nums: [3, 5, 5]
      layer_strides: [2, 2, 2]
      num_filters: [64, 128, 256]
      upsample_strides: [0.5, 1, 2]
      num_upsample_filter: [128, 128, 128]

loss:
  core_method: point_pillar_loss
  args:
    cls_weight: 1.0
    reg: 2.0

optimizer:
  core_method: Adam
  lr: 0.002
  args:
    eps: 1.0e-10
    weight_decay: 1.0e-4

lr_scheduler:
  core_method: multistep
  gamma: 0.1
  step_size: [15, 25]
