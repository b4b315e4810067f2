# Supplement, Table "Query sampling" (tab:ablations:query_sampling)
# row: Pseudo column, "Dyn. 5x"
# paper: RayIoU sem / dyn / occ: 23.3 / 21.2 / 44.5
# changes: dynamic classes up-weighted 5x (strategy dynamic)
# note: with a strategy other than uniform every valid pixel is lifted before the draw (slower
#   data loading)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/sampling-pseudo-dyn5.yaml
data:
  init_args:
    supervision:
      strategy: dynamic
      dynamic_factor: 5.0
