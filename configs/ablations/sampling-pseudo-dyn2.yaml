# Supplement, Table "Query sampling" (tab:ablations:query_sampling)
# row: Pseudo column, "Dyn. 2x"
# paper: RayIoU sem / dyn / occ: 23.9 / 22.1 / 45.1
# changes: dynamic classes up-weighted 2x (strategy dynamic)
# note: with a strategy other than uniform every valid pixel is lifted before the draw (slower
#   data loading)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/sampling-pseudo-dyn2.yaml
data:
  init_args:
    supervision:
      strategy: dynamic
      dynamic_factor: 2.0
