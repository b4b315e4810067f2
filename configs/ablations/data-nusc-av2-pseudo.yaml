# Main paper, Table "Adding AV2 data" (tab:datasets-pseudo)
# row: nuSc + AV2 ("The point cloud source is lidar")
# paper: RayIoU sem / dyn / occ: 26.0 / 23.8 / 50.8 (nuScenes only: 22.9 / 19.4 / 48.3)
# changes: the data block becomes a MixedDataModule of nuScenes and Argoverse 2; evaluation on
#   nuScenes (eval_dataset 0). nuScenes (datasets[0]) restates configs/queryocc.yaml's data block
#   with configs/ablations/pcd-source-lidar.yaml's lidar source, the row the table adds data
#   to (its nuScenes-only figures are the "Lidar" row of tab:ablations:point_cloud_source);
#   tests/test_ablation_configs.py checks the two never drift apart.
#   AV2 (datasets[1]): the same supervision as nuScenes, "lidar-derived pseudo point clouds":
#   its lidar labelled by projection into the semantic pseudo-labels (GroundedSAM) of its own
#   images, with the min-depth filter; no VFM features, no VFM head; lidar class frequencies.
# note: weights are not in the paper: proportional to each training set's keyframes per epoch
#   (what concatenating the two sets gives): nuScenes train 28,130 keyframes, AV2 Sensor train
#   700 logs of ~15.5 s at the 2 Hz keyframe rate, ~21,700 keyframes (docs/ablations.md).
#   AV2 needs a semantics cache under data/av2/sensor/pseudolabels: queryocc-prep semantics
#   --provider grounded_sam ... --config configs/queryocc.yaml --config <this file> --dataset
#   av2 --stage train (docs/pseudolabels.md). queryocc-prep depth --provider lidar would store
#   the same lidar as pseudo depth maps for a source: pseudo child; the table's caption says
#   the point cloud source is lidar, so the child reads its sweeps directly.
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/data-nusc-av2-pseudo.yaml
data:
  class_path: queryocc_pl.data.mixed_datamodule.MixedDataModule
  init_args:
    weights: [28.13, 21.7]  # thousands of training keyframes: nuScenes, AV2
    eval_dataset: 0  # validation / test on nuScenes (Occ3D ground truth)
    batch_size: 1
    num_workers: 6
    datasets:
      - class_path: queryocc_pl.data.nuscenes_datamodule.NuScenesDataModule
        init_args:
          dataroot: data/nuscenes
          version: v1.0-trainval
          train_split: train
          val_split: val
          pseudolabel_root: data/nuscenes/pseudolabels
          occ3d_root: data/nuscenes/gts
          image_size: [224, 704]
          batch_size: 1
          num_workers: 6
          supervision:
            source: lidar
            offsets: [-3, -2, -1, 0, 1, 2, 3]
            points_per_frame: 30000
            n_queries: 800000
            free_space_rays: false
            far_depth_targets: false
      - class_path: queryocc_pl.data.av2_datamodule.AV2DataModule
        init_args:
          root: data/av2/sensor            # train/, val/ of the AV2 Sensor release
          dataset_name: av2
          # given, so that a missing cache stops the set-up instead of training without targets
          pseudolabel_root: data/av2/sensor/pseudolabels
          image_size: [224, 704]
          keyframe_hz: 2.0                 # nuScenes' keyframe rate: the window spans 3 s alike
          supervision:
            source: lidar
            offsets: [-3, -2, -1, 0, 1, 2, 3]
            points_per_frame: 30000
            n_queries: 800000
            use_semantics: true            # GroundedSAM labels projected onto the lidar
model:
  init_args:
    class_weights: lidar
