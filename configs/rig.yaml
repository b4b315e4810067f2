# Your own recordings: the tiny network trained on rig logs (docs/datasets.md, "Rig logs") with
# lidar supervision. As shipped it reads simtown's scenes written as rig logs; make them first:
#
#   queryocc-sim --format rig --out data/simtown-rig --scenes 4 --frames 10 --val-scenes 1
#   queryocc-cli fit --config configs/rig.yaml
#
# (add --distort to queryocc-sim for lens-distorted cameras). For a recording of your own, point
# data.init_args.root at its folder and set image_size, keyframe_hz and the model (e.g.
# model: model/queryocc.yaml, trainer.accelerator: gpu).
# A rig log has no occupancy ground truth: validation reports ground-truth-free figures, the
# predicted occupancy's depth along the val frames' lidar rays against the lidar's range
# (val/depth_abs_rel, val/depth_delta1), and the supervision loss (val/loss).
seed_everything: 0
trainer:
  accelerator: auto
  devices: 1
  max_steps: 1000
  val_check_interval: 500
  check_val_every_n_epoch: null
  limit_val_batches: 20
  log_every_n_steps: 10
  default_root_dir: outputs/rig
  # Logger: wandb, offline unless WANDB_MODE=online and WANDB_API_KEY are set in the environment
  # (`wandb sync <run dir>` uploads an offline run later). Alternatives, same place:
  #   class_path: lightning.pytorch.loggers.TensorBoardLogger  (init_args: save_dir, name)
  #   class_path: lightning.pytorch.loggers.CSVLogger          (init_args: save_dir, name)
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: queryocc
      save_dir: outputs/rig
      name: rig
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        monitor: val/depth_abs_rel   # no ground truth: depth along the lidar rays, lower is better
        mode: min
        save_last: false          # last.ckpt comes from LastCheckpoint, every N steps
        filename: "best-{step}"
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args:
        logging_interval: step
    - class_path: queryocc_pl.callbacks.Throughput
    - class_path: queryocc_pl.callbacks.OccupancyPictures
      init_args:
        every_n_steps: 250
    # last.ckpt every N optimiser steps, whatever validation does (a kill loses < N steps);
    # `--ckpt_path last` continues the newest run of this config's output folder
    - class_path: queryocc_pl.callbacks.LastCheckpoint
      init_args:
        every_n_train_steps: 100
    # one line of progress (step/max, loss, samples/s, ETA) every N steps or S seconds
    - class_path: queryocc_pl.callbacks.ProgressLog
      init_args:
        every_n_steps: 50
        every_n_seconds: 30
    # predict's files: <token>.npz (key pred) and predict_report.json, in <log dir>/predictions
    - class_path: queryocc_pl.callbacks.OccupancyPredictionWriter
  # checkpoints are written to a temp file beside the target and renamed: never a truncated last
  plugins:
    - class_path: queryocc_pl.callbacks.AtomicCheckpointIO
model: model/tiny.yaml
data:
  class_path: queryocc_pl.data.rig_log_datamodule.RigLogDataModule
  init_args:
    root: data/simtown-rig       # holds logs/<log_id>/ and splits.json
    keyframe_hz: 2.0
    reference: null              # the lidar's clock (the first camera's in a log without lidar)
    sync_tolerance_s: null       # half each sensor's median frame interval
    image_size: [96, 256]
    batch_size: 1
    eval_batch_size: 1
    num_workers: 0               # as demo.yaml: on 2 cores a worker competes with torch
    pin_memory: false
    max_val_samples: 20
    supervision:
      source: lidar
      use_semantics: false       # no pseudo-labels: occupancy from the lidar only
      offsets: [-1, 0, 1]
      points_per_frame: 8000
      n_queries: 20000
      depth_stride: 8            # model/tiny.yaml lifts stride-8 features
