# Supplement, Table "Effect of combining additional datasets" (tab:ablations:datasets)
# row: nuSc + AV2
# paper: RayIoU sem / dyn / occ: 24.3 / 20.8 / 50.5 (nuScenes only: 22.9 / 19.4 / 48.3)
# changes: the data block becomes a MixedDataModule of nuScenes and Argoverse 2; evaluation on
#   nuScenes (eval_dataset 0). nuScenes (datasets[0]) restates configs/queryocc.yaml's data block
#   with configs/ablations/pcd-source-lidar.yaml's lidar source, the row the table adds data
#   to (its nuScenes-only figures are the "Lidar" row of tab:ablations:point_cloud_source);
#   tests/test_ablation_configs.py checks the two never drift apart. AV2 (datasets[1]): lidar
#   occupancy and VFM features, no semantics ("semantic pseudo-labels are available only for
#   nuScenes"). A VFM head of 16 dims (DINOv3 ViT-B PCA-reduced to 16, as
#   configs/model/queryocc_plus.yaml); lidar class frequencies.
# note: weights are not in the paper: proportional to each training set's keyframes per epoch
#   (what concatenating the two sets gives): nuScenes train 28,130 keyframes, AV2 Sensor train
#   700 logs of ~15.5 s at the 2 Hz keyframe rate, ~21,700 keyframes (docs/ablations.md).
#   AV2 needs a VFM cache under data/av2/sensor/pseudolabels: queryocc-prep vfm --provider
#   dinov3 --dim 16 --weights ... --config configs/queryocc.yaml --config <this file>
#   --dataset av2 --stage train (docs/pseudolabels.md).
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/data-nusc-av2.yaml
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
            use_semantics: false
            use_vfm: true
model:
  init_args:
    class_weights: lidar
    network:
      decoder:
        vfm_dim: 16
