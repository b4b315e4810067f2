# Supplement, Table "Input resolution" (tab:resolution_ablation); main paper, Figure "Image
#   resolution" (fig:image-resolution)
# row: "Main", 256x256
# paper: RayIoU sem / dyn / occ: 21.6 / 18.9 / 43.4; IoU sem / dyn / occ 19.1 / 10.2 / 54.1; FPS
#   14.1
# changes: image_size [256, 256]
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/resolution-main-256x256.yaml
data:
  init_args:
    image_size: [256, 256]
