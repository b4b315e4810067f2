# Main paper, Figure "Pseudo point cloud subsampling" (fig:pseudopcd-subsampling)
# row: 50k sampled points per frame
# paper: mRayIoU 23.3; training time 13.1 h
# changes: points_per_frame 50000 (the recipe: 30000, not a point of the figure)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/subsampling-50k.yaml
data:
  init_args:
    supervision:
      points_per_frame: 50000
