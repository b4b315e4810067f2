# Supplement, Table "Input resolution" (tab:resolution_ablation); main paper, Figure "Image
#   resolution" (fig:image-resolution)
# row: "w. VFM", 256x256
# paper: RayIoU sem / dyn / occ: 21.9 / 19.7 / 43.5; IoU sem / dyn / occ 19.6 / 10.8 / 54.5; FPS
#   13.4
# changes: image_size [256, 256]; VFM distillation on (use_vfm, decoder.vfm_dim 16)
# note: needs VFM features in the pseudo-label cache (queryocc-prep vfm); 16 dims as
#   configs/model/queryocc_plus.yaml
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/resolution-vfm-256x256.yaml
data:
  init_args:
    image_size: [256, 256]
    supervision:
      use_vfm: true
model:
  init_args:
    network:
      decoder:
        vfm_dim: 16
