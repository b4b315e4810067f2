# Supplement, Table "Input resolution" (tab:resolution_ablation); main paper, Figure "Image
#   resolution" (fig:image-resolution)
# row: "Main", 504x896
# paper: RayIoU sem / dyn / occ: 23.9 / 22.0 / 45.6; IoU sem / dyn / occ 21.9 / 14.0 / 55.1; FPS
#   6.4
# changes: image_size [496, 896]
# note: the paper's 504x896 is not divisible by 16 (the encoder's stride): 496x896 = the same
#   resize (scale 0.56), 8 px fewer rows cropped at the top
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/resolution-main-496x896.yaml
data:
  init_args:
    image_size: [496, 896]
