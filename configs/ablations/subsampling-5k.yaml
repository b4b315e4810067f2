# Main paper, Figure "Pseudo point cloud subsampling" (fig:pseudopcd-subsampling)
# row: 5k sampled points per frame
# paper: mRayIoU 23.2; training time 12.8 h
# changes: points_per_frame 5000 (the recipe: 30000, not a point of the figure)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/subsampling-5k.yaml
data:
  init_args:
    supervision:
      points_per_frame: 5000
