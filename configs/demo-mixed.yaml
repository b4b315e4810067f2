# The mixed-dataset CPU demo: the tiny network trained on one simtown drive written three ways —
# as nuScenes (6 cameras, pseudo-label supervision, as configs/demo.yaml), as Argoverse 2 (7 ring
# cameras, two merged lidars) and as nuPlan (8 cameras, merged point cloud), the latter two
# supervised as the paper mixes them — lidar occupancy plus VFM features (DINOv3 architecture,
# PCA to 16 dims), semantics from nuScenes only — by weight, with validation on simtown-as-nuScenes.
#
#   queryocc-cli fit --config configs/demo-mixed.yaml
#
# Fresh clone: nothing to run first. `data.init_args.prepare_simtown` makes SimtownMixedDataModule's
# prepare_data (Lightning runs it once per node, before setup) generate whichever of
# data/simtown-mixed/{nuscenes,av2,nuplan} is missing (queryocc-sim and its AV2/nuPlan exporters,
# a few minutes on 2 cores) and the AV2/nuPlan VFM caches
# (data/simtown-mixed/{av2,nuplan}/pseudolabels, by `queryocc-prep vfm` with a tiny random-init
# DINOv3-architecture ViT written to data/simtown-mixed/dinov3-tiny-random.pth: real DINOv3
# weights cannot be downloaded here); later runs reuse them. Generating by hand is the same:
#   queryocc-sim --out data/simtown-mixed/nuscenes --scenes 4 --frames 8 --val-scenes 1 --image-size 256 144
#   queryocc-sim --format av2 --out data/simtown-mixed/av2 ... (same scene arguments)
#   queryocc-sim --format nuplan --out data/simtown-mixed/nuplan ...
#   queryocc-prep vfm --config configs/demo-mixed.yaml --dataset simtown-av2 --weights W.pth ...
# (docs/pseudolabels.md, "Other datasets"; with real DINOv3 weights pass them as --weights)
# Every child must use the same image_size (checked) and n_queries (one batch stacks them).
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 500
  val_check_interval: 250
  check_val_every_n_epoch: null
  limit_val_batches: 8
  log_every_n_steps: 10
  # bit-exact runs on CPU: a killed and resumed run ends with the weights of an uninterrupted one
  deterministic: true
  default_root_dir: outputs/demo-mixed
  # Logger: wandb, offline unless WANDB_MODE=online and WANDB_API_KEY are set in the environment
  # (`wandb sync <run dir>` uploads an offline run later). Alternatives, same place:
  #   class_path: lightning.pytorch.loggers.TensorBoardLogger  (init_args: save_dir, name)
  #   class_path: lightning.pytorch.loggers.CSVLogger          (init_args: save_dir, name)
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: queryocc
      save_dir: outputs/demo-mixed
      name: simtown-mixed
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        monitor: val/RayIoU
        mode: max
        save_last: false          # last.ckpt comes from LastCheckpoint, every N steps
        filename: "best-{step}"
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args:
        logging_interval: step
    - class_path: queryocc_pl.callbacks.Throughput
    - class_path: queryocc_pl.callbacks.OccupancyPictures
      init_args:
        every_n_steps: 100
    # the validation scene as wandb 3D objects (predicted / GT voxels, ego box); nothing
    # without a WandbLogger
    - class_path: queryocc_pl.callbacks.VolumeObject3D
    # last.ckpt every N optimiser steps, whatever validation does (a kill loses < N steps);
    # `--ckpt_path last` continues the newest run of this config's output folder
    - class_path: queryocc_pl.callbacks.LastCheckpoint
      init_args:
        every_n_train_steps: 100
    # one line of progress (step/max, loss, samples/s, ETA) every N steps or S seconds, and at
    # each validation's start and end, where no progress bar shows it (output not a terminal:
    # SLURM, nohup, `make demo > log 2>&1`)
    - class_path: queryocc_pl.callbacks.ProgressLog
      init_args:
        every_n_steps: 50
        every_n_seconds: 30
    # predict's files: <token>.npz (Occ3D submission, key pred) and predict_report.json, in
    # <log dir>/predictions; kept last so that --trainer.callbacks.output_dir=DIR and
    # --trainer.callbacks.pictures=true set it from the command line
    - class_path: queryocc_pl.callbacks.OccupancyPredictionWriter
  # checkpoints are written to a temp file beside the target and renamed: never a truncated last
  plugins:
    - class_path: queryocc_pl.callbacks.AtomicCheckpointIO
model: model/tiny-vfm.yaml   # tiny.yaml + a VFM head (decoder.vfm_dim 16 = the caches' --dim)
data:
  class_path: simtown.datamodule.SimtownMixedDataModule   # MixedDataModule + generation
  init_args:
    weights: [0.5, 0.25, 0.25]   # nuScenes, AV2, nuPlan
    eval_dataset: 0              # validation/test on simtown-as-nuScenes (it has Occ3D GT)
    batch_size: 2
    eval_batch_size: 1
    num_workers: 0               # as demo.yaml: on 2 cores a worker competes with torch
    pin_memory: false
    seed: 0
    prepare_simtown:
      root: data/simtown-mixed
      formats: [nuscenes, av2, nuplan]
      scenes: 4
      frames: 8
      seed: 0
      val_scenes: 1
      image_size: [256, 144]
      lidar_azimuth_steps: 1024
      sweeps_per_keyframe: null  # real rates: AV2 10 Hz, nuPlan 20 Hz (keyframe_hz 2 below)
    datasets:
      - class_path: queryocc_pl.data.nuscenes_datamodule.NuScenesDataModule
        init_args:
          dataroot: data/simtown-mixed/nuscenes
          version: v1.0-simtown
          train_split: train
          val_split: val
          image_size: [96, 256]
          max_val_samples: 8
          dataset_name: simtown-nuscenes
          supervision:
            source: pseudo
            offsets: [-1, 0, 1]        # as demo.yaml
            points_per_frame: 8000
            n_queries: 20000
            depth_stride: 8  # model/tiny.yaml lifts stride-8 features
      - class_path: queryocc_pl.data.av2_datamodule.AV2DataModule
        init_args:
          root: data/simtown-mixed/av2
          keyframe_hz: 2.0
          image_size: [96, 256]
          dataset_name: simtown-av2
          supervision:
            source: lidar
            use_vfm: true              # the VFM cache prepare_data makes (queryocc-prep vfm)
            use_semantics: false       # semantics from nuScenes only, as the paper
            offsets: [-1, 0, 1]        # as demo.yaml
            points_per_frame: 8000
            n_queries: 20000
            depth_stride: 8  # model/tiny.yaml lifts stride-8 features
      - class_path: queryocc_pl.data.nuplan_datamodule.NuPlanDataModule
        init_args:
          root: data/simtown-mixed/nuplan
          train_db_dir: splits/trainval
          val_db_dir: splits/test
          keyframe_hz: 2.0
          image_size: [96, 256]
          dataset_name: simtown-nuplan
          supervision:
            source: lidar
            use_vfm: true              # the VFM cache prepare_data makes (queryocc-prep vfm)
            use_semantics: false       # semantics from nuScenes only, as the paper
            offsets: [-1, 0, 1]        # as demo.yaml
            points_per_frame: 8000
            n_queries: 20000
            depth_stride: 8  # model/tiny.yaml lifts stride-8 features
