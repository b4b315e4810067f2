"""The rendering supervision through the console script and the shipped demo config: the
command of the issue, ``queryocc-cli fit --config configs/demo.yaml
--model.init_args.supervision_mode=rendering --trainer.fast_dev_run=true``, on a tiny simtown."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from shipped_runs import CONFIGS, demo_csv_args, demo_overrides, run_cli, tail


@pytest.mark.parametrize("mode", ["rendering", "query+rendering"])
def test_fast_dev_run_of_the_demo_config_exits_0(
    simtown_root: Path, tmp_path: Path, mode: str
) -> None:
    result = run_cli(
        [
            "fit",
            "--config",
            str(CONFIGS / "demo.yaml"),
            f"--model.init_args.supervision_mode={mode}",
            "--trainer.fast_dev_run=true",
            *demo_overrides(simtown_root, tmp_path),
        ]
    )
    assert result.returncode == 0, tail(result)


def test_rendering_under_two_process_ddp_exits_0(simtown_root: Path, tmp_path: Path) -> None:
    """The paper's recipe runs DDP without ``find_unused_parameters``: in rendering mode the
    decoder's semantic head answers no query, and it must still take part in every reduction
    (an unused parameter would make the second step fail on every rank)."""
    result = run_cli(
        [
            "fit",
            "--config",
            str(CONFIGS / "demo.yaml"),
            "--model.init_args.supervision_mode=rendering",
            "--trainer.fast_dev_run=2",
            "--trainer.strategy=ddp",
            "--trainer.devices=2",
            *demo_overrides(simtown_root, tmp_path),
        ]
    )
    assert result.returncode == 0, tail(result)
    assert "max_steps=2` reached" in result.stderr + result.stdout


def test_rendering_losses_are_logged(simtown_root: Path, tmp_path: Path) -> None:
    """Two logged steps of the rendering mode: its three terms, no query term."""
    result = run_cli(
        [
            "fit",
            *demo_csv_args(simtown_root, tmp_path),
            "--model.init_args.supervision_mode=rendering",
            "--trainer.max_steps=2",
            "--trainer.log_every_n_steps=1",
            "--trainer.num_sanity_val_steps=0",
            "--trainer.limit_val_batches=0",
        ]
    )
    assert result.returncode == 0, tail(result)
    (metrics,) = tmp_path.rglob("metrics.csv")
    columns = set(next(csv.reader(metrics.open())))
    assert {"train/loss_render_depth", "train/loss_render_sem", "train/loss_depth"} <= columns
    assert "train/loss_occ" not in columns  # no query loss in this mode
