# Main paper, Table "PCD Source" (tab:ablations:point_cloud_source)
# row: "Pseudo + Lidar"
# paper: RayIoU sem / dyn / occ: 24.6 / 22.5 / 48.7
# changes: pseudo and lidar points together (up to points_per_frame of each); lidar class
#   frequencies (the supplement: combined trainings use the lidar frequencies)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/pcd-source-union.yaml
data:
  init_args:
    supervision:
      source: union
model:
  init_args:
    class_weights: lidar
