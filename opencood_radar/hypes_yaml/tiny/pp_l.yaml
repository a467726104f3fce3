# Tiny CPU version of the single-vehicle PointPillars family (hypes_yaml/truckscenes/pp_*.yaml), run on synthetic OPV2V-R with max_cav 1.
# Variant: PP-L (LiDAR only).
# The five files pp_l / pp_lr / pp_lr_a / pp_lr_a_vel / pp_lr_a_vel_temp differ only in the keys the
# variant changes (checked by tests/test_models/test_parts/test_parts_pp_family.py): name, modality.radar,
# model.args.radar_pillar / doppler_mask (radar), model.args.attention (+A),
# radar_pillar.pillar_vfe.use_velocity + use_velocity_mlp (+Vel), radar.history_frames and
# radar_pillar.pillar_vfe.use_time_lag (+Temp) (docs/reproduce.md, "Ablation ladder").
name: tiny_pp_l
root_dir: data/tiny/train
validate_dir: data/tiny/validate
test_dir: data/tiny/test
yaml_parser: load_radar_point_pillar_params   # ours (registered into OpenCOOD): also fills the lidar_pillar / radar_pillar grids

modality: &modality
  lidar: true
  radar: false
  camera: false

radar:
  history_frames: 0   # earlier radar scans aggregated with Eq. (2) (0 = current scan only)
  frame_dt: 0.1   # OPV2V-R frames are 0.1 s apart
  dynamic_eps: &dynamic_eps 0.5   # m/s, |v_r| > eps marks a dynamic point (Sec. 3.1)

train_params:
  batch_size: 2
  epoches: 2
  eval_freq: 1
  save_freq: 1
  max_cav: 1   # single vehicle

fusion:
  core_method: RadarIntermediateFusionDataset   # the tiny recipes run on simulated OPV2V-R (max_cav 1); hypes_yaml/truckscenes uses TruckScenesDataset
  args:
    proj_first: false
    cur_ego_pose_flag: true

preprocess:
  core_method: RadarVoxelPreprocessor
  args:
    voxel_size: &voxel_size [0.4, 0.4, 8.0]
    max_points_per_voxel: 16
    max_voxel_train: 2000
    max_voxel_test: 3000
  cav_lidar_range: &cav_lidar [-12.8, -12.8, -5.0, 12.8, 12.8, 3.0]

data_augment: []   # no geometric augmentation: it would distort the Doppler velocities (paper Sec. 4)

postprocess:
  core_method: VoxelPostprocessor
  anchor_args:
    cav_lidar_range: *cav_lidar
    l: 3.9
    w: 1.6
    h: 1.56
    r: [0, 90]
    feature_stride: 2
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
        num_filters: [16]
      point_pillar_scatter:
        num_features: 16   # grid_size written by the yaml_parser
    radar_pillar: null
    doppler_mask: null
    attention: null
    base_bev_backbone:
      layer_nums: [1, 1, 1]
      layer_strides: [2, 2, 2]
      num_filters: [16, 32, 64]
      upsample_strides: [1, 2, 4]
      num_upsample_filter: [16, 16, 16]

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
  step_size: [1]
