# Supplement, Table "Input resolution" (tab:resolution_ablation); main paper, Figure "Image
#   resolution" (fig:image-resolution)
# row: "w. VFM", 504x896
# paper: RayIoU sem / dyn / occ: 25.0 / 23.5 / 46.2; IoU sem / dyn / occ 22.7 / 15.0 / 56.0; FPS
#   6.2
# changes: image_size [496, 896]; VFM distillation on (use_vfm, decoder.vfm_dim 16)
# note: the paper's 504x896 is not divisible by 16 (the encoder's stride): 496x896 = the same
#   resize (scale 0.56), 8 px fewer rows cropped at the top
# note: needs VFM features in the pseudo-label cache (queryocc-prep vfm); 16 dims as
#   configs/model/queryocc_plus.yaml
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/resolution-vfm-496x896.yaml
data:
  init_args:
    image_size: [496, 896]
    supervision:
      use_vfm: true
model:
  init_args:
    network:
      decoder:
        vfm_dim: 16
