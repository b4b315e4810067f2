# Supplement, Table "Query sampling" (tab:ablations:query_sampling)
# row: Pseudo column, "Voxel-uni"
# paper: RayIoU sem / dyn / occ: 22.6 / 20.2 / 44.5
# changes: uniform over occupied 0.4 m voxels (strategy voxel)
# note: with a strategy other than uniform every valid pixel is lifted before the draw (slower
#   data loading)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/sampling-pseudo-voxel.yaml
data:
  init_args:
    supervision:
      strategy: voxel
