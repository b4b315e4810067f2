# Supplement, Table "Input resolution" (tab:resolution_ablation); main paper, Figure "Image
#   resolution" (fig:image-resolution)
# row: "Main", 900x1600
# paper: RayIoU sem / dyn / occ: 24.7 / 23.1 / 45.9; IoU sem / dyn / occ 22.9 / 15.3 / 55.5; FPS
#   2.4
# changes: image_size [896, 1600]
# note: the paper's 900x1600 is not divisible by 16 (the encoder's stride): 896x1600 = the same
#   resize (scale 1.00), 4 px fewer rows cropped at the top
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/resolution-main-896x1600.yaml
data:
  init_args:
    image_size: [896, 1600]
