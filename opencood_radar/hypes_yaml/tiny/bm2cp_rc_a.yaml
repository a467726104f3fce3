# BM2CP RC + A (ablation row, paper Table 5: + mask-guided attention)
# tiny CPU geometry: range [-32, 32] x [-16, 16] x [-4, 4] m, voxel 0.8 x 0.8 x 4 m (nz = 2), narrow channels
# (ResNet-18 layout at 1/8 width); optimiser as the official BM2CP recipe, cosine schedule over the run's own length.
# Complete OpenCOOD-schema file (no inheritance); LC -> RC -> RCA and the ladder RC -> RC+A -> RC+Vel+A -> RCA differ
# only in the keys the paper's variant changes (docs/models.md, docs/reproduce.md).
name: tiny_bm2cp_rc_a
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
  camera: true

radar:
  format: npy_multi
  num_sensors: 6
  history_frames: 0   # Temp off
  frame_dt: 0.1
  dynamic_eps: &dynamic_eps 0.5
  history_compensation: true
  ego_velocity: backward   # causal: backward difference of the poses (central: offline only)

camera:
  depth_source: radar   # the point cloud whose projection guides (replaces) the predicted camera depth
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
    feature_stride: 4
  target_args:
    pos_threshold: 0.6
    neg_threshold: 0.45
    score_threshold: 0.2
  order: hwl
  max_num: 100
  nms_thresh: 0.15

model:
  core_method: point_pillar_bm2cp_radar
  args:
    voxel_size: *voxel_size
    lidar_range: *cav_lidar
    anchor_number: *anchor_num
    max_cav: *max_cav
    pillar_modality: radar
    pc_params:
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
    img_params:
      grid_conf:   # the camera voxel grid equals the point-cloud voxel grid (voxel-level fusion)
        xbound: [-32.0, 32.0, 0.8]
        ybound: [-16.0, 16.0, 0.8]
        zbound: [-4.0, 4.0, 4.0]
        ddiscr: [2.0, 50.0, 48]
        mode: LID
      img_downsample: 8
      bev_dim: 16
      image_encoder:
        name: resnet18
        pretrained: null
        base_channels: 8
        chain_channels: 32
      depth_supervision: false   # true: also return depth logits / targets; use loss point_pillar_depth_loss
    modality_fusion:
      img_mask_threshold: 0.5
      mask_grad: none   # the released hard threshold (straight_through: our option)
      bev_backbone:   # ResNet BEV backbone
        layer_nums: [1, 1, 1]
        layer_strides: [2, 2, 2]
        num_filters: [16, 32, 64]
        upsample_strides: [1, 2, 4]
        num_upsample_filter: [32, 32, 32]
      shrink_header:
        use: true
        kernal_size: [3]
        stride: [2]
        padding: [1]
        dim: [&out_channels 32]
        input_dim: 96
    collaborative_fusion:
      voxel_size: *voxel_size
      downsample_rate: 1
      in_channels: *out_channels
      multi_scale: true
      agg_operator:
        mode: ATTEN
        feature_dim: *out_channels
      communication: {}   # adaptive: confidence > the modality fusion's threshold map, per cell
    doppler_mask:
      mode: soft
      tau: 4.0
      eps: *dynamic_eps
      reduce: max
      dilation: 3
    attention:   # A: mask-guided attention stages
      pre_fusion_gate:
        init_gamma: 0.0
      channel_gate:
        reduction: 4
        init_gamma: 0.0
      spatial_attention:
        kernel_size: 7
        norm: bn
        init_gamma: 0.0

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
    weight_decay: 1.0e-2

# cosine decay over the run's own epoch count (train_params.epoches, or a preset's --epochs), so every short
# run ends at lr_min (the official multistep [10, 20] never decays in a run of a few epochs)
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
