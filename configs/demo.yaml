# The CPU demo on the embedded simtown world (`make demo`): the tiny network, pseudo-label
# supervision from the generated cache, evaluation on the simtown val split with the paper's
# 15-class self-supervised protocol.
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 1000
  val_check_interval: 500
  check_val_every_n_epoch: null
  limit_val_batches: 20
  log_every_n_steps: 10
  # bit-exact runs on CPU: a killed and resumed run ends with the weights of an uninterrupted one
  deterministic: true
  default_root_dir: outputs/demo
  # Logger: wandb, offline unless WANDB_MODE=online and WANDB_API_KEY are set in the environment
  # (`wandb sync <run dir>` uploads an offline run later). Alternatives, same place:
  #   class_path: lightning.pytorch.loggers.TensorBoardLogger  (init_args: save_dir, name)
  #   class_path: lightning.pytorch.loggers.CSVLogger          (init_args: save_dir, name)
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: queryocc
      save_dir: outputs/demo
      name: simtown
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
        every_n_steps: 250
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
model: model/tiny.yaml
data:
  class_path: simtown.datamodule.SimtownDataModule   # NuScenesDataModule + generation
  init_args:
    dataroot: data/simtown
    version: v1.0-simtown
    train_split: train
    val_split: val
    image_size: [96, 256]
    batch_size: 1             # 800 updates of one sample learned more than 400 of two, same time
    eval_batch_size: 1
    # on 2 cores a loader worker competes with the 2 torch threads: 0.54 s per step in-process
    # vs 0.63 s with one worker (measured); raise it where there are spare cores
    num_workers: 0
    pin_memory: false
    max_val_samples: 20         # 5 keyframes from each of the 4 val scenes
    # a fresh clone needs no prior step: prepare_data generates this world at dataroot when it is
    # missing (the same one `make demo` / `queryocc-sim --out data/simtown` make; ~100 s on 2 cores)
    prepare_simtown:
      scenes: 16
      frames: 10
      seed: 0
      val_scenes: 4
      workers: 2
    supervision:
      source: pseudo
      # 3 frames (paper: 7, 3 back + 1 + 3 forward): the tiny model answers t = 0 better (RayIoU 17.7 vs 15.5, docs/experiments.md)
      offsets: [-1, 0, 1]
      points_per_frame: 8000
      n_queries: 20000          # half the queries: 0.46 vs 0.57 s per step, no loss in RayIoU
      depth_stride: 8           # model/tiny.yaml lifts stride-8 features (encoder.feature_stride)
      free_ray_length_m: 50.0   # sky rays end at 50 m: their negatives land in the evaluated volume
      negative_sampling: volume # as many negatives per m^3 far away as near (see SupervisionConfig)
      # camera rays for --model.init_args.supervision_mode=rendering (unused by the query mode):
      # 256 rays x (48 + 32) samples decode about as many points as the 20k queries of a step
      render_rays: 256
