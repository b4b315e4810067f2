# Supplement, Table "Query sampling" (tab:ablations:query_sampling)
# row: Pseudo column, "Dyn. 10x"
# paper: RayIoU sem / dyn / occ: 23.6 / 22.0 / 45.3
# changes: dynamic classes up-weighted 10x (strategy dynamic)
# note: with a strategy other than uniform every valid pixel is lifted before the draw (slower
#   data loading)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/sampling-pseudo-dyn10.yaml
data:
  init_args:
    supervision:
      strategy: dynamic
      dynamic_factor: 10.0
