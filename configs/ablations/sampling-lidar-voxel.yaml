# Supplement, Table "Query sampling" (tab:ablations:query_sampling)
# row: Lidar column, "Voxel-uni"
# paper: RayIoU sem / dyn / occ: 21.6 / 18.8 / 47.7
# changes: uniform over occupied 0.4 m voxels (strategy voxel); lidar supervision with lidar class
#   frequencies
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/sampling-lidar-voxel.yaml
data:
  init_args:
    supervision:
      strategy: voxel
      source: lidar
model:
  init_args:
    class_weights: lidar
