# Supplement, Table "Effect of combining additional datasets" (tab:ablations:datasets)
# row: nuSc + AV2 + nuPl
# paper: RayIoU sem / dyn / occ: 25.0 / 22.3 / 50.1 (nuScenes only: 22.9 / 19.4 / 48.3)
# changes: the data block becomes a MixedDataModule of nuScenes, Argoverse 2 and nuPlan
#   (the NAVSIM logs); evaluation on nuScenes (eval_dataset 0).
#   nuScenes (datasets[0]) restates configs/queryocc.yaml's data block with
#   configs/ablations/pcd-source-lidar.yaml's lidar source, the row the table adds data to (its
#   nuScenes-only figures are the "Lidar" row of tab:ablations:point_cloud_source);
#   tests/test_ablation_configs.py checks the two never drift apart.
#   AV2 (datasets[1]) and nuPlan (datasets[2]): lidar occupancy and VFM features, no semantics
#   ("semantic pseudo-labels are available only for nuScenes"). A VFM head of 16 dims (DINOv3
#   ViT-B PCA-reduced to 16, as configs/model/queryocc_plus.yaml); lidar class frequencies.
# note: weights are not in the paper: proportional to each training set's keyframes per epoch
#   (what concatenating the sets gives): nuScenes train 28,130 keyframes, AV2 Sensor train
#   700 logs of ~15.5 s at 2 Hz (~21,700), NAVSIM navtrain about 103,300 (docs/ablations.md).
#   nuPlan on the NAVSIM logs: copy NAVSIM's scene filters navtrain.yaml and navtest.yaml
#   (navsim/planning/script/config/common/train_test_split/scene_filter/ of the NAVSIM
#   repository) to data/nuplan/; their log_names are the allow-lists (every 2 Hz keyframe of
#   those logs is used, NAVSIM's token filter is not applied).
#   AV2 and nuPlan need VFM caches: queryocc-prep vfm (as data-nusc-av2.yaml and
#   data-nusc-nuplan.yaml say) with --dataset av2 and --dataset nuplan.
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/data-nusc-av2-nuplan.yaml
data:
  class_path: queryocc_pl.data.mixed_datamodule.MixedDataModule
  init_args:
    weights: [28.13, 21.7, 103.3]  # thousands of keyframes: nuSc, AV2, nuPl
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
      - class_path: queryocc_pl.data.nuplan_datamodule.NuPlanDataModule
        init_args:
          root: data/nuplan                # splits/<trainval|test>/*.db, sensor_blobs/
          dataset_name: nuplan
          # given, so that a missing cache stops the set-up instead of training without targets
          pseudolabel_root: data/nuplan/pseudolabels
          train_db_dir: splits/trainval    # NAVSIM's navtrain is a subset of trainval ...
          train_logs: data/nuplan/navtrain.yaml   # ... its scene filter's log_names
          val_db_dir: splits/test          # (validation is on nuScenes; navtest keeps the
          val_logs: data/nuplan/navtest.yaml      #  child's own val index small)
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
