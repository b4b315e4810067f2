"""DDP on CPU: 2 processes (gloo, launched by torchrun) train a few steps of a tiny config.

* Their gradients are all-reduced: the ranks train on different samples yet end with identical
  parameters, moved from the (identical) initial ones, equal to a single-process run that
  accumulates the same per-rank batches over 2 micro-batches per step. Accumulation, not one
  batch of 2: the backbone's BatchNorm normalises each forward by its own batch statistics and
  the semantic CE is a class-weighted mean over its batch, so one batch of the union is another
  computation; accumulating the ranks' batches (loss / 2 each) is DDP's gradient exactly.
* Their test metrics (the occupancy-threshold sweep's included) equal a single-process test of
  the same checkpoint on the same data, and every test sample is evaluated exactly once (3
  samples over 2 ranks: no padding duplicate).

The torchrun launches take minutes on 2 cores: those tests are ``slow`` (``make test-all``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
import torch
import yaml
from ops_synthetic import TrainingRecord
from shipped_runs import run_torchrun, tail

from queryocc_pl.cli.main import cli_main
from queryocc_pl.data.sampling import EpochIndexSampler

HERE = Path(__file__).parent
#: optimiser steps of each training run
MAX_STEPS = 2


def _make_config(
    root: Path, devices: int, accumulate_grad_batches: int = 1, record_dir: Path | None = None
) -> Path:
    """The tiny config on ``devices`` CPU processes, one training sample per batch and process,
    with a :class:`TrainingRecord` callback (saving to ``record_dir`` when given)."""
    record: dict[str, Any] = {"class_path": "ops_synthetic.TrainingRecord"}
    if record_dir is not None:
        record["init_args"] = {"dirpath": str(record_dir)}
    config = {
        "seed_everything": 0,
        "trainer": {
            "accelerator": "cpu",
            "devices": devices,
            "strategy": "ddp" if devices > 1 else "auto",
            "max_steps": MAX_STEPS,
            "accumulate_grad_batches": accumulate_grad_batches,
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
                },
                record,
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


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One torchrun launch of ``ddp_worker.py`` (fit, then test): its output folder, with each
    rank's training record in ``record/``."""
    root = tmp_path_factory.mktemp("ddp")
    config = _make_config(root, devices=2, record_dir=root / "record")
    result = run_torchrun([str(HERE / "ddp_worker.py"), str(config)])
    assert result.returncode == 0, result.stderr[-4000:]
    return root


def _load_record(path: Path) -> dict[str, Any]:
    return torch.load(path, map_location="cpu", weights_only=True)


def _assert_trained(losses: list[float], nonfinite_logged: list[bool], steps: int) -> None:
    """``steps`` batches, each with a finite positive loss, none skipped as non-finite."""
    assert len(losses) == steps, losses
    assert all(math.isfinite(x) and x > 0 for x in losses), losses
    assert not any(nonfinite_logged), nonfinite_logged


@pytest.mark.slow
def test_two_process_ddp_steps_equal_a_single_process_accumulation_of_their_batches(
    ddp_run: Path, tmp_path: Path
) -> None:
    ranks = [_load_record(ddp_run / "record" / f"training_rank{r}.pt") for r in (0, 1)]
    for rank in ranks:
        _assert_trained(rank["losses"], rank["nonfinite_logged"], MAX_STEPS)
    # different samples on the two ranks, hence different local gradients at every step
    seen = [{t for step in rank["tokens"] for t in step} for rank in ranks]
    assert [len(s) for s in seen] == [MAX_STEPS, MAX_STEPS]
    assert not seen[0] & seen[1], seen
    names = sorted(ranks[0]["final"])
    assert names == sorted(ranks[1]["final"]) == sorted(ranks[0]["initial"])
    for name in names:
        assert torch.equal(ranks[0]["initial"][name], ranks[1]["initial"][name]), name
        # one all-reduced gradient, one optimiser step: bit-identical on every rank
        assert torch.equal(ranks[0]["final"][name], ranks[1]["final"][name]), name
    moved = [n for n in names if not torch.equal(ranks[0]["final"][n], ranks[0]["initial"][n])]
    assert moved == names  # AdamW moved every parameter: the steps were taken

    # one process, 2 micro-batches of one sample per optimiser step: rank 0's then rank 1's
    single_config = _make_config(tmp_path, devices=1, accumulate_grad_batches=2)
    run = cli_main(["fit", "--config", str(single_config)])
    assert run.trainer.world_size == 1
    assert run.trainer.global_step == MAX_STEPS
    (single,) = [c for c in run.trainer.callbacks if isinstance(c, TrainingRecord)]
    _assert_trained(single.losses, single.nonfinite_logged, 2 * MAX_STEPS)
    interleaved = [rank["tokens"][step] for step in range(MAX_STEPS) for rank in ranks]
    assert single.tokens == interleaved
    assert sorted(single.final) == names
    for name in names:
        assert torch.equal(single.initial[name], ranks[0]["initial"][name]), name
        # bit-exact in practice (fl(g0 / 2 + g1 / 2) both ways); the tolerance only admits
        # kernel reassociation, far below a step's change (lr 1e-3)
        torch.testing.assert_close(
            ranks[0]["final"][name],
            single.final[name],
            rtol=1e-5,
            atol=1e-7,
            msg=lambda m, name=name: f"{name}: {m}",
        )


@pytest.mark.slow
def test_two_process_ddp_test_metrics_equal_a_single_process_run(
    ddp_run: Path, tmp_path: Path
) -> None:
    ddp_reports = sorted(ddp_run.rglob("test_metrics.json"))
    assert len(ddp_reports) == 1
    ddp = json.loads(ddp_reports[0].read_text())
    last = next(ddp_run.rglob("last.ckpt"))

    single_config = _make_config(tmp_path / "single", devices=1)
    run = cli_main(["test", "--config", str(single_config), f"--ckpt_path={last}"])
    assert run.trainer.world_size == 1
    single = json.loads((Path(run.trainer.log_dir) / "test_metrics.json").read_text())
    for key in ("RayIoU", "RayIoU@1", "RayIoU@2", "RayIoU@4", "mIoU", "IoU_geo"):
        assert ddp[key] == single[key], key
    assert ddp["per_class"] == single["per_class"]
    assert [r["threshold"] for r in ddp["threshold_sweep"]["rows"]] == [0.3, 0.5, 0.7]
    assert ddp["threshold_sweep"] == single["threshold_sweep"]


@pytest.mark.slow
def test_a_non_finite_loss_on_one_rank_skips_the_step_on_every_rank(tmp_path: Path) -> None:
    """Rank 1's loss is non-finite at step 0, rank 0's is not: both skip it (no hang)."""
    config_path = _make_config(tmp_path / "nan", devices=2)
    config = yaml.safe_load(config_path.read_text())
    config["model"]["class_path"] = "ops_synthetic.NonFiniteOnRankOne"
    config["trainer"]["max_steps"] = MAX_STEPS
    config_path.write_text(yaml.safe_dump(config))
    result = run_torchrun(["-m", "queryocc_pl.cli.main", "fit", "--config", str(config_path)])
    assert result.returncode == 0, result.stderr[-4000:]
    # both ranks skipped the step (a rank that stepped alone would have hung the other) and
    # went on in lock-step to max_steps
    assert "rank 0: global_step 2" in result.stdout, result.stdout[-2000:]
    assert "rank 1: global_step 2" in result.stdout, result.stdout[-2000:]
    assert result.stderr.count("non-finite loss at step 0") == 2, result.stderr[-4000:]


@pytest.mark.slow
def test_an_input_error_on_one_rank_ends_the_launch_with_its_one_line_message(
    tmp_path: Path,
) -> None:
    """Rank 1 cannot read its training samples, rank 0 can: rank 1 exits 2 with the one-line
    message naming the file and its rank, torchrun ends rank 0 (no hang, bounded by the
    timeout) and the launch fails."""
    config_path = _make_config(tmp_path / "bad", devices=2)
    config = yaml.safe_load(config_path.read_text())
    config["data"]["class_path"] = "ops_synthetic.UnreadableOnRankOne"
    config_path.write_text(yaml.safe_dump(config))
    result = run_torchrun(["-m", "queryocc_pl.cli.main", "fit", "--config", str(config_path)])
    assert result.returncode != 0, tail(result)
    errors = [line for line in result.stderr.splitlines() if ": error" in line]
    assert len(errors) == 1, tail(result)
    assert errors[0].startswith(
        "queryocc-cli fit: error (rank 1): image file missing: /data/samples/CAM_FRONT/"
    ), tail(result)
    assert "exitcode  : 2" in result.stderr, tail(result)  # torchrun's summary of rank 1
    # rank 0, whose collective failed when rank 1 went away: one line, no traceback
    assert "[rank0]: Traceback" not in result.stderr, tail(result)
    stopped = [line for line in result.stderr.splitlines() if ": stopped (rank 0)" in line]
    assert len(stopped) <= 1, tail(result)  # none when torchrun ended it first
