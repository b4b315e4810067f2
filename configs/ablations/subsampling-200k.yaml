# Main paper, Figure "Pseudo point cloud subsampling" (fig:pseudopcd-subsampling)
# row: 200k sampled points per frame
# paper: mRayIoU 23.3; training time 16.5 h
# changes: points_per_frame 200000 (the recipe: 30000, not a point of the figure)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/subsampling-200k.yaml
data:
  init_args:
    supervision:
      points_per_frame: 200000
