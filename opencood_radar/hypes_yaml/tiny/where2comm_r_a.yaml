# Where2comm-R+A (4D radar only + Doppler-guided attention; no Vel, no Temp): R with LR+A's attention section
# tiny CPU geometry: range [-32, 32] x [-16, 16] x [-4, 4] m, voxel 0.8 x 0.8 x 4 m (nz = 2), small channels. Complete OpenCOOD-schema file (no inheritance); variants of the family differ only in the keys
# their variant changes (tests/test_models/test_yaml_variants.py).
name: tiny_where2comm_r_a
root_dir: data/tiny_opv2v_r/train
validate_dir: data/tiny_opv2v_r/validate
test_dir: data/tiny_opv2v_r/test
yaml_parser: load_radar_point_pillar_params

train_params:
  batch_size: 2
  epoches: 2
  eval_freq: 2
  save_freq: 2
  max_cav: &max_cav 5

fusion:
  core_method: RadarIntermediateFusionDataset
  args:
    proj_first: true
    comm_range: 70.0

modality:
  lidar: false
  radar: true
  camera: false

radar:
  format: npy_multi
  num_sensors: 6
  history_frames: 0   # Temp off: history aggregation (Eq. 2) belongs to the full A variant (paper Table 5)
  frame_dt: 0.1
  dynamic_eps: &dynamic_eps 0.5
  history_compensation: true
  ego_velocity: backward   # causal: backward difference of the poses (central: offline only)

camera:
  depth_source: lidar
  cams: [0, 1, 2, 3]
  final_dim: &final_dim [64, 96]

preprocess:
  core_method: RadarVoxelPreprocessor
  args:
    voxel_size: &voxel_size [0.8, 0.8, 4.0]
    max_points_per_voxel: 16
    max_voxel_train: 4000
    max_voxel_test: 4000
    backend: torch
  cav_lidar_range: &cav_lidar [-32.0, -16.0, -4.0, 32.0, 16.0, 4.0]

data_augment: []   # no geometric augmentation: it would distort the Doppler patterns (§4.1)

postprocess:
  core_method: VoxelPostprocessor
  gt_range: *cav_lidar
  anchor_args:
    cav_lidar_range: *cav_lidar
    l: 3.9
    w: 1.6
    h: 1.56
    r: [0, 90]
    num: &anchor_num 2
    feature_stride: 2
  target_args:
    pos_threshold: 0.6
    neg_threshold: 0.45
    score_threshold: 0.2
  order: hwl
  max_num: 100
  nms_thresh: 0.15

model:
  core_method: point_pillar_where2comm_radar
  args:
    voxel_size: *voxel_size
    lidar_range: *cav_lidar
    anchor_number: *anchor_num
    max_cav: *max_cav
    radar_pillar:
      pillar_vfe:
        use_norm: true
        num_filters: [16]
        velocity_scale: 10.0
        use_velocity: false   # Vel off: no velocity channel in the PFN input (docs/reproduce.md, Ablation ladder)
        use_velocity_mlp: false   # Vel off: no Eq. (5) MLP either
        velocity_hidden_dim: 8
        velocity_embed_dim: 8
        use_time_lag: false
      point_pillar_scatter:
        num_features: 16
        grid_size: null   # filled by load_radar_point_pillar_params (nx, ny, nz)
    doppler_mask:
      mode: soft
      tau: 4.0
      eps: *dynamic_eps
      reduce: max
      dilation: 3
    attention:
      pre_fusion_gate:
        init_gamma: 1.0   # tiny recipe: a zero-start gain never leaves 0 on small data (docs/analysis/lra_fog.md)
      channel_gate:
        reduction: 4
        init_gamma: 1.0   # tiny recipe: a zero-start gain never leaves 0 on small data (docs/analysis/lra_fog.md)
      spatial_attention:
        kernel_size: 7
        norm: bn
        init_gamma: 1.0   # tiny recipe: a zero-start gain never leaves 0 on small data (docs/analysis/lra_fog.md)
    base_bev_backbone:
      resnet: true   # Where2comm's ResNet BEV backbone (BasicBlock stages)
      layer_nums: [1, 1, 1]
      layer_strides: [2, 2, 2]
      num_filters: [16, 32, 64]
      upsample_strides: [1, 2, 4]
      num_upsample_filter: [32, 32, 32]
    shrink_header:
      kernal_size: [3]
      stride: [1]
      padding: [1]
      dim: [&out_channels 32]
      input_dim: 96
    fusion_args:
      voxel_size: *voxel_size
      downsample_rate: 1
      in_channels: *out_channels
      multi_scale: true
      fuser:   # a registered fuser (opencood_radar.registry.FUSERS; docs/extending.md)
        core_method: where2comm
        args: {}
      communication:
        thre: 0.01
        gaussian_smooth:
          k_size: 5
          c_sigma: 1.0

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

# cosine decay over the run's own epoch count (train_params.epoches, or the reproduce preset's --epochs, which
# overrides it), so every preset (tiny 1 epoch ... demo) ends at lr_min; the former multistep [10, 20] decayed
# 100x by epoch 20 whatever the run length
lr_scheduler:
  core_method: cosineannealwarm
  warmup_epoches: 1
  warmup_lr: 2.0e-4
  lr_min: 2.0e-5

wild_setting:
  seed: 20
  async: false
  async_mode: sim
  async_overhead: 0
  loc_err: false
  xyz_std: 0.0
  ryp_std: 0.0
  data_size: 1.06
  transmission_speed: 27
  backbone_delay: 0
