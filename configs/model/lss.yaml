# "Original LSS" ablation (first row of the paper's LCS table) at tiny size: uniform depth bins,
# short range (+-40 m, linear grid, features beyond it dropped as LSS does: out_of_range drop),
# no contraction and no point encoding (raw p_d * eps features). Same size as tiny.yaml; input
# 96x256 for CPU demos.
class_path: queryocc_pl.model.lightning_module.QueryOccModule
init_args:
  # trained from scratch on CPU (no pretrained weights offline), so the encoder gets the full
  # learning rate; the paper's 1e-6 is for a pretrained DINOv3 backbone
  lr: 5.0e-3
  encoder_lr: 5.0e-3
  warmup_steps: 30
  # voxels above this probability are occupied; chosen on the simtown *train* split, where
  # RayIoU peaks at 0.7-0.75 (queries are half free, half occupied, but free voxels outnumber
  # occupied ones ~20:1 in the evaluated volume, so an unsure model's 0.5 is far too eager)
  occ_threshold: 0.7
  # as tiny.yaml: unweighted semantics (the paper's weights are nuScenes frequencies)
  class_weights: none
  network:
    hidden_dim: 32
    encoder:
      backbone: regnetx_002
      pretrained: false
      calib_hidden_dim: 32
      feature_stride: 8       # as tiny.yaml: only the lifting differs
    lcs:
      depth_bins: uniform
      n_depth_bins: 24
      d_min_m: 1.0
      d_max_m: 40.0
      contraction: false
      range_m: 40.0
      out_of_range: drop     # the paper's short-range rows: nothing beyond +-40 m is splatted
      grid_size: 96          # 0.83 m cells over +-40 m
      point_encoding: false
    bev:
      n_resblocks: 4
      n_deformable_layers: 1
      attention_strides: [2, 4]
      n_heads: 4
      n_points: 2
      dynamic_kernels: 2
    decoder:
      n_offsets: 2
      n_refine_blocks: 2
      fourier_bands: 8
      vfm_dim: 0
