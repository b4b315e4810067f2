# Supplement, Table "Input resolution" (tab:resolution_ablation); main paper, Figure "Image
#   resolution" (fig:image-resolution)
# row: "w. VFM", 900x1600
# paper: RayIoU sem / dyn / occ: 25.8 / 24.2 / 46.4; IoU sem / dyn / occ 23.1 / 16.4 / 56.3; FPS
#   2.4
# changes: image_size [896, 1600]; VFM distillation on (use_vfm, decoder.vfm_dim 16)
# note: the paper's 900x1600 is not divisible by 16 (the encoder's stride): 896x1600 = the same
#   resize (scale 1.00), 4 px fewer rows cropped at the top
# note: needs VFM features in the pseudo-label cache (queryocc-prep vfm); 16 dims as
#   configs/model/queryocc_plus.yaml
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/resolution-vfm-896x1600.yaml
data:
  init_args:
    image_size: [896, 1600]
    supervision:
      use_vfm: true
model:
  init_args:
    network:
      decoder:
        vfm_dim: 16
