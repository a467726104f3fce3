"""The converter's tables: why a source key is dropped, how Scope's collaboration keys map, and the few facts of
other layers it needs (held here so that ``config/`` imports nothing above it)."""
from __future__ import annotations

import fnmatch
from typing import List, Tuple

#: the beta range V2X-R's MDD code runs with (its YAML's beta_start / beta_end are not read by its code)
MDD_CODE_BETAS = {"diffusion.beta_start": 0.005, "diffusion.beta_end": 0.05}
# why a source key is not carried when our template has no key for it (glob over the dotted source path)
_DROPS: List[Tuple[str, str]] = [
    ("data_dir", "DAIR-V2X dataset root; our dataset reads root_dir / validate_dir / test_dir only"),
    ("train_sim", "V2X-R swaps the weather LiDAR into 3 of 7 training samples; ours reads one LiDAR file per frame "
                  "(lidar.file_name) and the clean target from reference_lidar: set them for your data"),
    ("eval_sim", "V2X-R's switch to evaluate on its weather LiDAR; ours: inference --data lidar.file_name=..."),
    ("sim_weather", "V2X-R's weather-file suffix; ours: lidar.file_name (e.g. '{ts}_fog.pcd') for the data you train on"),
    ("use_DeLidar", "V2X-R takes its MDD target from the weather file's per-point labels; ours from reference_lidar "
                    "(the clean LiDAR of the frame; docs/data.md)"),
    ("model.args.anchor_num", "a copy of model.args.anchor_number"),
    ("train_params.frame", "Scope's number of previous frames; this variant reads none (ours: temporal.frames, "
                           "the SCOPE_L / SCOPE_LR variants)"),
    ("device", "BM2CP's YAML-anchor variable; our device is chosen with `train --device`"),
    ("train", "BM2CP's YAML-anchor variable; train or test mode is set by the command"),
    ("noise_setting.args.pos_mean", "our localisation noise is zero-mean (wild_setting.xyz_std / ryp_std)"),
    ("noise_setting.args.rot_mean", "our localisation noise is zero-mean (wild_setting.xyz_std / ryp_std)"),
    ("fusion.args.clip_pc", "our voxeliser always drops the points outside preprocess.cav_lidar_range"),
    ("fusion.args.grid_conf*", "BM2CP's copy for its dataset; ours reads model.args.img_params.grid_conf"),
    ("model.args.compression", "feature compression (0 = none in the source); ours sends uncompressed features"),
    ("model.args.backbone_fix", "frozen-backbone fine-tuning; ours always trains the whole model"),
    ("model.args.head_dim", "ours sizes the detection head from shrink_header.dim"),
    ("model.args.outC", "ours sizes the detection head from shrink_header.dim"),
    ("model.args.proj_first", "BM2CP's copy; ours reads fusion.args.proj_first (kept there)"),
    ("model.args.supervise_single", "per-agent auxiliary supervision; ours supervises the fused output only"),
    ("model.args.dcn*", "deformable-convolution neck; ours has none"),
    ("model.args.pc_params.sample_freq", "DAIR-V2X frame rate of BM2CP; ours: radar.frame_dt"),
    ("model.args.collaborative_fusion.freq", "DAIR-V2X frame rate of BM2CP; ours: radar.frame_dt"),
    ("loss.args.flow_weight", "weight of BM2CP's flow loss; ours has no flow head"),
    ("model.args.pc_params.voxel_size", "BM2CP's copy of preprocess.args.voxel_size (ours: model.args.voxel_size)"),
    ("model.args.pc_params.lidar_range", "BM2CP's copy of preprocess.cav_lidar_range (ours: model.args.lidar_range)"),
    ("model.args.modality_fusion.compression", "feature compression (0 = none in the source); ours has none"),
    ("model.args.modality_fusion.bev_backbone.encode_first",
     "ours fuses the two modalities on the BEV maps before the backbone"),
    ("model.args.modality_fusion.bev_backbone.multi_scale", "ours reads multi_scale from the collaborative-fusion section"),
    ("model.args.modality_fusion.bev_backbone.voxel_size", "a copy of preprocess.args.voxel_size"),
    ("model.args.modality_fusion.shrink_header.use", "ours applies shrink_header whenever the section is present"),
    ("model.args.base_bev_backbone.compression", "feature compression (0 = none in the source); ours has none"),
    ("model.args.base_bev_backbone.voxel_size", "a copy of preprocess.args.voxel_size"),
    ("model.args.device", "BM2CP's copy of its device variable; our device is chosen with `train --device`"),
    ("model.args.train", "BM2CP's copy of its train-mode variable; set by the command"),
    ("model.args.img_params.use_depth_gt",
     "ours always guides the camera depth with the projected point cloud (camera.depth_source)"),
    ("model.args.img_params.depth_supervision", "ours trains no separate depth loss"),
]
# the collaboration section of a Scope source into our Scope (keys relative to fusion_args):
# (move, our key, reason) | (expect, our value, reason if it differs) | (drop, reason)
_SCOPE_COLLAB = {
    "agg_operator.mode": ("expect", "Deform", "Scope's cross-agent fusion is deformable attention "
                          "(fusion_args.cross_agent)"),
    "agg_operator.n_head": ("move", "cross_agent.heads", "heads of the deformable cross-agent attention"),
    "agg_operator.feature_dim": ("drop", "ours sizes the cross-agent attention from in_channels"),
    "agg_operator.depth": ("expect", 1, "ours runs one deformable cross-agent layer per backbone level"),
    "agg_operator.embed_pos": ("drop", "an option of Scope's official transformer (off in its files); not built"),
    "agg_operator.with_spe": ("drop", "an option of Scope's official transformer (off in its files); not built"),
    "agg_operator.with_scm": ("drop", "an option of Scope's official transformer (off in its files); not built"),
    "agg_operator.hetero": ("drop", "an option of Scope's official transformer (off in its files); not built"),
    "temporal": ("expect", "self", "Scope's temporal context is the ego's own previous frames"),
    "frame": ("drop", "a copy of train_params.frame (ours: temporal.frames)"),
    "only_ego": ("expect", False, "ours fuses the collaborators"),
    "n_head": ("drop", "a Where2comm setting Scope does not read (the cross-agent heads: agg_operator.n_head)"),
    "dropout_rate": ("drop", "a Where2comm setting Scope does not read (ours: cross_agent.dropout, official 0.3)"),
    "only_attention": ("drop", "a Where2comm setting Scope does not read"),
    "temporal_fusion.layers": ("expect", 1, "ours runs one temporal LSTM layer"),
    "temporal_fusion.channel": ("drop", "the temporal module's input width: ours takes shrink_header.dim"),
    "temporal_fusion.gate": ("expect", False, "off in V2X-R's Scope files; ours has no such switch"),
    "temporal_fusion.n_head": ("drop", "not an option of our temporal module (docs/models.md, Scope)"),
    "temporal_fusion.rte_ratio": ("drop", "not an option of our temporal module (docs/models.md, Scope)"),
}
# known source keys whose counterpart our template may lack (dropped with this reason when it does)
_NO_TARGET = [("model.args.*base_bev_backbone.resnet", "Where2comm's ResNet-block backbone switch")]
# ... the same inside the collaborative-fusion section (keys relative to it)
_COLLAB_DROPS = [
    ("n_head", "multi-head attention of Where2comm's fusion; our ATTEN fusion is single-head per location"),
    ("dropout_rate", "attention dropout of Where2comm's fusion; ours has none"),
    ("only_attention", "Where2comm's attention-only switch; ours is always attention (or MAX)"),
    ("layer_nums", "a copy of the backbone's layer_nums; ours reads the backbone section"),
    ("num_filters", "a copy of the backbone's num_filters; ours reads the backbone section"),
    ("communication.round", "ours runs one communication round"),
    # Scope's (official point_pillar_scope) settings, for a target without them
    ("temporal", "Scope's temporal-context switch ('self': the ego's own previous frames); this variant reads "
                 "no previous frames"),
    ("frame", "Scope's copy of train_params.frame; this variant reads no previous frames"),
    ("temporal_fusion.*", "Scope's temporal module; this variant has none"),
    ("only_ego", "Scope's switch to skip the collaborators (false: fuse them, as ours)"),
    ("agg_operator.n_head", "heads of Scope's deformable cross-agent attention; this variant's fusion has none"),
    ("agg_operator.depth", "layers of Scope's deformable cross-agent attention; this variant's fusion has none"),
    ("agg_operator.embed_pos", "an option of Scope's official transformer (off in its files); not built"),
    ("agg_operator.with_spe", "an option of Scope's official transformer (off in its files); not built"),
    ("agg_operator.with_scm", "an option of Scope's official transformer (off in its files); not built"),
    ("agg_operator.hetero", "an option of Scope's official transformer (off in its files); not built"),
    ("communication.*", "our template's communication section has no such key (see its comment)"),
    ("freq", "DAIR-V2X frame rate of BM2CP; ours: radar.frame_dt"),
]
# camera augmentation keys of BM2CP's data_aug_conf that ours has no counterpart for
_CAM_DROPS = {
    "resize_lim": "ours resizes every image to final_dim (no random resize)",
    "rot_lim": "ours applies no image rotation augmentation",
    "rand_flip": "ours applies no image flip augmentation",
    "bot_pct_lim": "ours applies no random crop",
    "H": "ours reads the image size from the files",
    "W": "ours reads the image size from the files",
    "Ncams": "follows camera.cams",
}
# copies of the range / voxel / counts that always follow the user's values (reported as derived)
_COPY_SUFFIXES = ("model.args.voxel_size", "model.args.lidar_range", "model.args.max_cav", "model.args.anchor_number",
                  "fusion_args.voxel_size", "collaborative_fusion.voxel_size", "anchor_args.cav_lidar_range", "postprocess.gt_range")
# keys our code reads although the templates leave them out (so the source value is carried)
_EXTRA_TARGETS = {"fusion.args.cur_ego_pose_flag", "preprocess.args.voxelize_on", "fov"}


def _match(path: str, pattern: str) -> bool:
    return fnmatch.fnmatchcase(path, pattern)
