# Supplement, Table "Query sampling" (tab:ablations:query_sampling)
# row: Lidar column, "Dyn. 10x"
# paper: RayIoU sem / dyn / occ: 23.8 / 21.6 / 47.0
# changes: dynamic classes up-weighted 10x (strategy dynamic); lidar supervision with lidar class
#   frequencies
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/sampling-lidar-dyn10.yaml
data:
  init_args:
    supervision:
      strategy: dynamic
      dynamic_factor: 10.0
      source: lidar
model:
  init_args:
    class_weights: lidar
