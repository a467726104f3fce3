# BM2CP RC + Vel + A (ablation row, paper Table 5: + velocity-conditioned PillarVFE)
# paper geometry (§4.1): range [-140, 140] x [-40, 40] x [-4, 4] m, voxel 0.4 x 0.4 x 4 m (nz = 2); BM2CP's official
# OPV2V hyper-parameters (batch 1, img_downsample 8, Adam lr 0.002, weight decay 1e-2, multistep [10, 20] x 0.2, 50 epochs).
# Complete OpenCOOD-schema file (no inheritance); LC -> RC -> RCA and the ladder RC -> RC+A -> RC+Vel+A -> RCA differ
# only in the keys the paper's variant changes (docs/models.md, docs/reproduce.md).
name: opv2v_r_bm2cp_rc_vel_a
root_dir: data/OPV2V-R/train
validate_dir: data/OPV2V-R/validate
test_dir: data/OPV2V-R/test
yaml_parser: load_radar_point_pillar_params

train_params:
  batch_size: 1
  epoches: 50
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
  final_dim: &final_dim [300, 400]

preprocess:
  core_method: RadarVoxelPreprocessor
  args:
    voxel_size: &voxel_size [0.4, 0.4, 4.0]
    max_points_per_voxel: 32
    max_voxel_train: 32000
    max_voxel_test: 70000
    backend: torch
  cav_lidar_range: &cav_lidar [-140.0, -40.0, -4.0, 140.0, 40.0, 4.0]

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
        num_filters: [64]
        velocity_scale: 10.0
        use_velocity: true   # Vel: velocity channels in the PFN input ...
        use_velocity_mlp: true   # ... encoded by the velocity MLP of Eq. (5)
        velocity_hidden_dim: 16
        velocity_embed_dim: 16
        use_time_lag: false
      point_pillar_scatter:
        num_features: 64
        grid_size: null   # filled by load_radar_point_pillar_params (nx, ny, nz)
    img_params:
      grid_conf:   # the camera voxel grid equals the point-cloud voxel grid (voxel-level fusion)
        xbound: [-140.0, 140.0, 0.4]
        ybound: [-40.0, 40.0, 0.4]
        zbound: [-4.0, 4.0, 4.0]
        ddiscr: [2.0, 50.0, 48]
        mode: LID
      img_downsample: 8
      bev_dim: 64
      image_encoder:
        name: efficientnet-b0   # BM2CP's trunk (efficientnet_pytorch names); resnet18 / 34 / 50 also built
        pretrained: null   # path to efficientnet_pytorch's efficientnet-b0 weights (.pth); never downloaded
        chain_channels: 256
      depth_supervision: false   # true: also return depth logits / targets; use loss point_pillar_depth_loss
    modality_fusion:
      img_mask_threshold: 0.5
      mask_grad: none   # the released hard threshold (straight_through: our option)
      bev_backbone:   # ResNet BEV backbone
        layer_nums: [3, 4, 5]
        layer_strides: [2, 2, 2]
        num_filters: [64, 128, 256]
        upsample_strides: [1, 2, 4]
        num_upsample_filter: [128, 128, 128]
      shrink_header:
        use: true
        kernal_size: [3]
        stride: [2]
        padding: [1]
        dim: [&out_channels 256]
        input_dim: 384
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
        reduction: 16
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

lr_scheduler:
  core_method: multistep
  gamma: 0.2
  step_size: [10, 20]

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
