# Supplement, Table "Query sampling" (tab:ablations:query_sampling)
# row: Lidar column, "Dyn. 5x"
# paper: RayIoU sem / dyn / occ: 24.3 / 22.1 / 47.8
# changes: dynamic classes up-weighted 5x (strategy dynamic); lidar supervision with lidar class
#   frequencies
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/sampling-lidar-dyn5.yaml
data:
  init_args:
    supervision:
      strategy: dynamic
      dynamic_factor: 5.0
      source: lidar
model:
  init_args:
    class_weights: lidar
