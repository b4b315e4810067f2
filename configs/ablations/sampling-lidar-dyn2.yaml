# Supplement, Table "Query sampling" (tab:ablations:query_sampling)
# row: Lidar column, "Dyn. 2x"
# paper: RayIoU sem / dyn / occ: 23.4 / 20.6 / 48.1
# changes: dynamic classes up-weighted 2x (strategy dynamic); lidar supervision with lidar class
#   frequencies
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/sampling-lidar-dyn2.yaml
data:
  init_args:
    supervision:
      strategy: dynamic
      dynamic_factor: 2.0
      source: lidar
model:
  init_args:
    class_weights: lidar
