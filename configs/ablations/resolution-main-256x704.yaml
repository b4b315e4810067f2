# Supplement, Table "Input resolution" (tab:resolution_ablation); main paper, Figure "Image
#   resolution" (fig:image-resolution)
# row: "Main", 256x704
# paper: RayIoU sem / dyn / occ: 23.6 / 21.7 / 45.2; IoU sem / dyn / occ 21.3 / 13.2 / 55.0; FPS
#   11.3 (the main paper's figure: mRayIoU 23.2, occ 44.5)
# changes: image_size [256, 704]
# note: the table's reference row; configs/queryocc.yaml itself uses 224x704 (its comment: the
#   supplement's table says 256x704)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/resolution-main-256x704.yaml
data:
  init_args:
    image_size: [256, 704]
