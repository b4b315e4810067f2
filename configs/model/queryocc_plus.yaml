# QueryOcc+ (sec. 3.3): high-resolution input, camera + lidar supervision, VFM distillation.
# Input images 900x1600 (a data setting; 900 is not divisible by 16: crop or pad to 896x1600).
# Backbone weights: ConvNeXt-Base pretrained with DINOv3 (`pretrained: true`: timm reads them
# from your Hugging Face hub cache, `hf download timm/convnext_base.dinov3_lvd1689m` puts them
# there), or set `pretrained_file:` to a local timm checkpoint (.safetensors / .pth) of
# convnext_base. Without either, queryocc-cli stops before reading any data and says so.
class_path: queryocc_pl.model.lightning_module.QueryOccModule
init_args:
  class_weights: lidar   # the paper uses the lidar frequencies for the union source
  network:
    hidden_dim: 160
    encoder:
      backbone: convnext_base.dinov3_lvd1689m
      pretrained: true         # DINOv3 from the hub cache; or pretrained_file below
      pretrained_file: null
      calib_hidden_dim: 64
    lcs:
      depth_bins: log_linear   # alpha 0.3, d_near 40 m, d_far 100 m, infinity bin at 180 m
      n_depth_bins: 64
      d_min_m: 1.0
      d_near_m: 40.0
      d_far_m: 100.0
      alpha: 0.3
      infinity_m: 180.0
      contraction: true
      k_hr_m: 40.0
      beta: 0.8
      grid_size: 625           # 0.16 m cells inside +-40 m
      z_range_m: [-2.0, 8.0]
      point_encoding: true
      fourier_bands: 16        # log-linear in [1, 10]
      fourier_min_freq: 1.0
      fourier_max_freq: 10.0
    bev:
      n_resblocks: 10
      n_deformable_layers: 4
      attention_strides: [2, 4, 8]
      n_heads: 8
      n_points: 4
      dynamic_kernels: 4
    decoder:
      n_offsets: 4
      n_refine_blocks: 2
      vfm_dim: 16              # DINOv3 ViT-B features PCA-reduced to 16 dims
  # Occupancy threshold: the paper does not state its own; 0.5 is the probability midpoint and
  # the default. It moves IoU_geo and RayIoU a lot, so choose it per trained model on the val
  # split, all candidates in one pass (docs/commands.md, "Threshold selection"):
  #   queryocc-cli validate --config configs/queryocc.yaml --ckpt_path C \
  #     --model.init_args.threshold_sweep=[0.3,0.4,0.5,0.6,0.7,0.8]
  # then test with --model.init_args.occ_threshold=<the best>.
  occ_threshold: 0.5
