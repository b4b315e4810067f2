"""DDP on CPU: 2 processes (gloo, launched by torchrun) train a few steps of a tiny config; their
test metrics (the occupancy-threshold sweep's included) equal a single-process test of the same
checkpoint on the same data, and every
test sample is evaluated exactly once (3 samples over 2 ranks: no padding duplicate)."""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from shipped_runs import run_torchrun

from queryocc_pl.cli.main import cli_main
from queryocc_pl.data.sampling import EpochIndexSampler

HERE = Path(__file__).parent


def _make_config(root: Path, devices: int) -> Path:
    config = {
        "seed_everything": 0,
        "trainer": {
            "accelerator": "cpu",
            "devices": devices,
            "strategy": "ddp" if devices > 1 else "auto",
            "max_steps": 2,
            "limit_val_batches": 0,
            "enable_progress_bar": False,
            "enable_model_summary": False,
            "default_root_dir": str(root),
            "logger": {
                "class_path": "lightning.pytorch.loggers.CSVLogger",
                "init_args": {"save_dir": str(root), "name": "ddp"},
            },
            "callbacks": [
                {
                    "class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
                    "init_args": {"save_last": True},
                }
            ],
        },
        "model": {
            "class_path": "queryocc_pl.model.lightning_module.QueryOccModule",
            "init_args": {
                "warmup_steps": 1,
                "encoder_lr": 1e-3,  # a random-init backbone at the paper's 1e-6 is refused
                "eval_chunk_size": 320_000,
                "threshold_sweep": [0.3, 0.5, 0.7],  # its metrics sync over the ranks too
                "network": {
                    "hidden_dim": 16,
                    "encoder": {
                        "backbone": "regnetx_002",
                        "pretrained": False,
                        "calib_hidden_dim": 8,
                    },
                    "lcs": {"n_depth_bins": 8, "grid_size": 32, "fourier_bands": 4},
                    "bev": {
                        "n_resblocks": 1,
                        "n_deformable_layers": 1,
                        "attention_strides": [2],
                        "n_heads": 2,
                        "n_points": 2,
                    },
                    "decoder": {
                        "n_offsets": 2,
                        "n_refine_blocks": 1,
                        "fourier_bands": 4,
                        "vfm_dim": 0,
                    },
                },
            },
        },
        "data": {
            "class_path": "ops_synthetic.SyntheticDataModule",
            "init_args": {"n_train": 4, "n_test": 3, "batch_size": 1},
        },
    }
    path = root / f"config_{devices}.yaml"
    root.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(config))
    return path


def test_eval_shares_partition_the_set_and_train_shares_are_padded() -> None:
    eval_shares = [
        list(EpochIndexSampler(5, False, rank=r, world_size=2, pad=False)) for r in (0, 1)
    ]
    assert eval_shares == [[(0, 0), (2, 0), (4, 0)], [(1, 0), (3, 0)]]
    train = [EpochIndexSampler(5, True, seed=1, rank=r, world_size=2) for r in (0, 1)]
    shares = [[i for i, _ in s] for s in train]
    assert [len(s) for s in shares] == [3, 3]
    assert set(shares[0] + shares[1]) == {0, 1, 2, 3, 4}  # all covered, one repeated
    order = train[0].global_order()
    assert shares[0] == order[0::2]
    assert shares[1] == [*order[1::2], order[0]]


def test_two_process_ddp_test_metrics_equal_a_single_process_run(tmp_path: Path) -> None:
    config = _make_config(tmp_path / "ddp", devices=2)
    result = run_torchrun([str(HERE / "ddp_worker.py"), str(config)])
    assert result.returncode == 0, result.stderr[-4000:]
    ddp_reports = sorted((tmp_path / "ddp").rglob("test_metrics.json"))
    assert len(ddp_reports) == 1
    ddp = json.loads(ddp_reports[0].read_text())
    last = next((tmp_path / "ddp").rglob("last.ckpt"))

    single_config = _make_config(tmp_path / "single", devices=1)
    run = cli_main(["test", "--config", str(single_config), f"--ckpt_path={last}"])
    assert run.trainer.world_size == 1
    single = json.loads((Path(run.trainer.log_dir) / "test_metrics.json").read_text())
    for key in ("RayIoU", "RayIoU@1", "RayIoU@2", "RayIoU@4", "mIoU", "IoU_geo"):
        assert ddp[key] == single[key], key
    assert ddp["per_class"] == single["per_class"]
    assert [r["threshold"] for r in ddp["threshold_sweep"]["rows"]] == [0.3, 0.5, 0.7]
    assert ddp["threshold_sweep"] == single["threshold_sweep"]


def test_a_non_finite_loss_on_one_rank_skips_the_step_on_every_rank(tmp_path: Path) -> None:
    """Rank 1's loss is non-finite at step 0, rank 0's is not: both skip it (no hang)."""
    config_path = _make_config(tmp_path / "nan", devices=2)
    config = yaml.safe_load(config_path.read_text())
    config["model"]["class_path"] = "ops_synthetic.NonFiniteOnRankOne"
    config["trainer"]["max_steps"] = 2
    config_path.write_text(yaml.safe_dump(config))
    result = run_torchrun(["-m", "queryocc_pl.cli.main", "fit", "--config", str(config_path)])
    assert result.returncode == 0, result.stderr[-4000:]
    # both ranks skipped the step (a rank that stepped alone would have hung the other) and
    # went on in lock-step to max_steps
    assert "rank 0: global_step 2" in result.stdout, result.stdout[-2000:]
    assert "rank 1: global_step 2" in result.stdout, result.stdout[-2000:]
    assert result.stderr.count("non-finite loss at step 0") == 2, result.stderr[-4000:]
