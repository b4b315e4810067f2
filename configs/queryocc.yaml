# QueryOcc, the paper's main recipe (sec. 3.3 and the supplement): ConvNeXt-Base (DINOv3),
# 224x704 input, Metric3D depth + GroundedSAM pseudo-labels (prepare them with `queryocc-prep`),
# 7-frame window (3 back, 3 forward), 30k points per frame, 800k queries per sample,
# AdamW wd 1e-4, lr 1e-6 encoder / 1e-4 rest, cosine with 6k warm-up, 300k steps.
# The paper trains on 4 A100 (~30 GB each); batch 4 = 1 per GPU x 4 GPUs here. With fewer GPUs,
# keep the global batch (accumulate_grad_batches) or scale the learning rates linearly.
seed_everything: 0
trainer:
  accelerator: gpu
  devices: 4
  strategy: ddp
  precision: bf16-mixed
  max_steps: 300000
  val_check_interval: 10000
  check_val_every_n_epoch: null
  limit_val_batches: 500
  log_every_n_steps: 50
  gradient_clip_val: 35.0
  default_root_dir: outputs/queryocc
  # Logger: wandb, offline unless WANDB_MODE=online and WANDB_API_KEY are set in the environment
  # (`wandb sync <run dir>` uploads an offline run later). Alternatives, same place:
  #   class_path: lightning.pytorch.loggers.TensorBoardLogger  (init_args: save_dir, name)
  #   class_path: lightning.pytorch.loggers.CSVLogger          (init_args: save_dir, name)
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: queryocc
      save_dir: outputs/queryocc
      name: queryocc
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
        every_n_steps: 5000
    # the validation scene as wandb 3D objects (predicted / GT voxels, ego box); nothing
    # without a WandbLogger
    - class_path: queryocc_pl.callbacks.VolumeObject3D
    # last.ckpt every N optimiser steps, whatever validation does (a kill loses < N steps);
    # `--ckpt_path last` continues the newest run of this config's output folder
    - class_path: queryocc_pl.callbacks.LastCheckpoint
      init_args:
        every_n_train_steps: 2000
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
model: model/queryocc.yaml
data:
  class_path: queryocc_pl.data.nuscenes_datamodule.NuScenesDataModule
  init_args:
    dataroot: data/nuscenes            # holds v1.0-trainval/, samples/, sweeps/
    version: v1.0-trainval
    train_split: train
    val_split: val
    pseudolabel_root: data/nuscenes/pseudolabels
    occ3d_root: data/nuscenes/gts      # Occ3D-nuScenes gts/<scene>/<token>/labels.npz
    image_size: [224, 704]             # the supplement's table says 256x704; both work
    batch_size: 1
    num_workers: 6
    supervision:
      source: pseudo
      offsets: [-3, -2, -1, 0, 1, 2, 3]
      points_per_frame: 30000
      n_queries: 800000
      # the paper as written: pseudo depth beyond max_depth_m (180 m, the sky) is no supervision.
      # configs/queryocc_extended.yaml turns this project's two additions on (docs/datasets.md).
      free_space_rays: false
      far_depth_targets: false
