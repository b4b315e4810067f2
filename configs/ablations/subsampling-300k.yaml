# Main paper, Figure "Pseudo point cloud subsampling" (fig:pseudopcd-subsampling)
# row: 300k sampled points per frame
# paper: mRayIoU 23.5; training time 20.3 h
# changes: points_per_frame 300000 (the recipe: 30000, not a point of the figure)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/subsampling-300k.yaml
data:
  init_args:
    supervision:
      points_per_frame: 300000
