"""Random init of the backbone at a learning rate meant for pretrained weights: refused by
``queryocc-cli fit`` unless ``allow_random_init: true``, which then trains, at that learning rate,
with a warning. In-process through ``cli_main`` on the demo config (the check runs before the
model is built, the same for every config); the console script's refusal of the paper config is
``tests/ops/test_shipped_configs_run.py``'s."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import torch
from shipped_runs import demo_csv_args

from queryocc_pl.cli.main import cli_main

PAPER_ENCODER_LR = 1e-6


def _args(root: Path, out: Path) -> list[str]:
    """One training step of the demo config on ``root`` at the paper's encoder learning rate."""
    return [
        "fit",
        *demo_csv_args(root, out),
        "--trainer.max_steps=1",
        "--trainer.limit_val_batches=0",
        "--trainer.num_sanity_val_steps=0",
        f"--model.init_args.encoder_lr={PAPER_ENCODER_LR}",
    ]


def test_random_init_at_a_pretrained_lr_is_refused_without_the_opt_in(
    simtown_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli_main(_args(simtown_root, tmp_path / "refused"))
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "random init at encoder_lr 1e-06" in err
    assert "allow_random_init" in err
    assert not (tmp_path / "refused").exists()  # before the trainer made its folders


def test_allow_random_init_trains_at_that_lr_with_a_warning(
    simtown_root: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, logger="queryocc_pl"):
        fit = cli_main(
            [
                *_args(simtown_root, tmp_path),
                "--model.init_args.network.encoder.allow_random_init=true",
            ]
        )
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(
        "trains from random init at encoder_lr 1e-06 (allow_random_init: true)" in m
        for m in warnings
    ), warnings
    assert fit.trainer.global_step == 1
    module = fit.model
    assert module.network_config.encoder.allow_random_init is True
    (optimizer,) = fit.trainer.optimizers
    (encoder_group,) = [g for g in optimizer.param_groups if g["name"] == "encoder"]
    assert encoder_group["initial_lr"] == pytest.approx(PAPER_ENCODER_LR)
    backbone = list(module.network.encoder.backbone.parameters())
    assert {id(p) for p in encoder_group["params"]} == {id(p) for p in backbone}
    assert all(torch.isfinite(p).all() for p in module.parameters())
