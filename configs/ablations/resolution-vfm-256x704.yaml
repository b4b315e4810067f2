# Supplement, Table "Input resolution" (tab:resolution_ablation); main paper, Figure "Image
#   resolution" (fig:image-resolution)
# row: "w. VFM", 256x704
# paper: RayIoU sem / dyn / occ: 23.9 / 22.3 / 45.0; IoU sem / dyn / occ 21.5 / 13.5 / 55.5; FPS
#   10.9
# changes: image_size [256, 704]; VFM distillation on (use_vfm, decoder.vfm_dim 16)
# note: needs VFM features in the pseudo-label cache (queryocc-prep vfm); 16 dims as
#   configs/model/queryocc_plus.yaml
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/resolution-vfm-256x704.yaml
data:
  init_args:
    image_size: [256, 704]
    supervision:
      use_vfm: true
model:
  init_args:
    network:
      decoder:
        vfm_dim: 16
