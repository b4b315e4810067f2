"""Each run's resolved ``config.yaml`` lies in its own run folder, never over another run's:
under the demo's ``WandbLogger`` the run's ``<save_dir>/<project>/<run id>`` (the folder of its
checkpoints), not the ``save_dir`` every run shares; a folder that holds another config keeps it.
"""

from __future__ import annotations

from pathlib import Path

import yaml
from shipped_runs import CONFIGS, cli_in_process, demo_overrides

from queryocc_pl.cli.run_config import free_config_path


def _fit(root: Path, out: Path, lr: float, *extra: str) -> None:
    """One step of the demo config (its wandb logger, offline) at learning rate ``lr``."""
    cli_in_process(
        [
            "fit",
            "--config",
            str(CONFIGS / "demo.yaml"),
            *demo_overrides(root, out),
            "--trainer.max_steps=1",
            "--trainer.limit_val_batches=0",
            "--trainer.num_sanity_val_steps=0",
            f"--model.init_args.lr={lr}",
            *extra,
        ]
    )


def _lr(path: Path) -> float:
    return float(yaml.safe_load(path.read_text())["model"]["init_args"]["lr"])


def test_two_wandb_fits_into_one_folder_keep_their_own_config(
    simtown_root: Path, tmp_path: Path
) -> None:
    import wandb

    out = tmp_path / "out"
    _fit(simtown_root, out, 0.001)
    wandb.finish()  # as the end of the first process: the second run is a run of its own
    _fit(simtown_root, out, 0.002)
    wandb.finish()
    assert not (out / "config.yaml").exists()  # the shared save_dir holds none
    runs = sorted((out / "queryocc").glob("*/config.yaml"), key=lambda p: p.stat().st_mtime)
    assert [_lr(path) for path in runs] == [0.001, 0.002]
    for config in runs:  # beside the run's own checkpoints
        assert list((config.parent / "checkpoints").glob("last*.ckpt")), config.parent


def test_a_folder_with_another_config_keeps_it(tmp_path: Path) -> None:
    (tmp_path / "config.yaml").write_text("lr: 0.001\n")
    assert free_config_path(tmp_path, "config.yaml", "lr: 0.001\n") is None  # the same: kept
    assert free_config_path(tmp_path, "config.yaml", "lr: 0.002\n") == tmp_path / "config.1.yaml"
    (tmp_path / "config.1.yaml").write_text("lr: 0.002\n")
    assert free_config_path(tmp_path, "config.yaml", "lr: 0.003\n") == tmp_path / "config.2.yaml"
