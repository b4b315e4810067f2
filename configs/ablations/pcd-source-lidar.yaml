# Main paper, Table "PCD Source" (tab:ablations:point_cloud_source)
# row: "Lidar"
# paper: RayIoU sem / dyn / occ: 22.9 / 19.4 / 48.3
# changes: supervision from lidar labelled by camera projection; lidar class frequencies
# note: also the Lidar/Uniform row of tab:ablations:query_sampling and the nuScenes-only rows of
#   tab:datasets-pseudo and tab:ablations:datasets
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/pcd-source-lidar.yaml
data:
  init_args:
    supervision:
      source: lidar
model:
  init_args:
    class_weights: lidar
