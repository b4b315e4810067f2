# configs/model/tiny.yaml with a VFM distillation head (decoder.vfm_dim 16, lambda_vfm 0.5 as the
# paper): configs/demo-mixed.yaml supervises its AV2 and nuPlan parts with lidar occupancy and
# DINOv3-architecture features PCA-reduced to 16 dims (`queryocc-prep vfm --dim 16`). Everything
# else is tiny.yaml's.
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
  # the paper weights classes by the log-frequencies of its nuScenes pseudo-labels; simtown's
  # frequencies differ, and unweighted CE gave the 800-step demo RayIoU 14.5 vs 13.1 (docs/experiments.md)
  class_weights: none
  network:
    hidden_dim: 32
    encoder:
      backbone: regnetx_002   # 2.3 M params; resnet18 also works (about 0.2 s slower per CPU step)
      pretrained: false
      calib_hidden_dim: 32
      feature_stride: 8       # 12x32 cells per 96x256 camera: 4x the frustum points of stride 16
    lcs:
      depth_bins: log_linear
      n_depth_bins: 24
      contraction: true
      grid_size: 96          # 0.83 m cells inside +-40 m
      point_encoding: true
      fourier_bands: 8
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
      vfm_dim: 16             # = the caches' `queryocc-prep vfm --dim`
