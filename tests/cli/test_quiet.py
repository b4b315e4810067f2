"""What ``queryocc-cli`` prints around a run: its progress lines (the shipped config's
``ProgressLog``), and none of the third-party messages a user cannot act on (Lightning's
litlogger tip and its own deprecations, wandb's anonymous and git-root warnings), while the
warnings a user can act on stay."""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterator
from pathlib import Path

import lightning.pytorch as pl
import pytest
import wandb.errors.term
from shipped_runs import CONFIGS, cli_in_process, demo_overrides, run_cli, tail

from queryocc_pl.cli.quiet import (
    _TIP_FILTER,
    LIGHTNING_RANK_ZERO_LOGGER,
    prepare_wandb_loggers,
    quiet_third_party,
)

#: what the third-party noise looks like, wherever it is printed
NOISE = (
    "💡 Tip",
    "litlogger",
    "litmodels",
    "The anonymous setting has no effect",
    "git root",
    "LeafSpec",
)
#: a warning of Lightning's that the user can act on (the demo's log_every_n_steps on a tiny set)
ACTIONABLE = "is smaller than the logging interval Trainer(log_every_n_steps=10)"


@pytest.fixture
def unfiltered() -> Iterator[None]:
    """Lightning's logger without the tip filter (an earlier cli_main of this worker added it),
    and wandb's once-per-process warnings not yet printed; restored afterwards."""
    rank_zero = logging.getLogger(LIGHTNING_RANK_ZERO_LOGGER)
    had_filter = _TIP_FILTER in rank_zero.filters
    rank_zero.removeFilter(_TIP_FILTER)
    printed = set(wandb.errors.term._printed_messages)
    wandb.errors.term._printed_messages.clear()
    yield
    wandb.errors.term._printed_messages.update(printed)
    if had_filter:
        rank_zero.addFilter(_TIP_FILTER)


def _noise_in(text: str) -> list[str]:
    return [marker for marker in NOISE if marker in text]


@pytest.mark.usefixtures("unfiltered")
def test_lightning_tips_and_its_own_deprecations_are_filtered_other_messages_stay(
    caplog: pytest.LogCaptureFixture, capfd: pytest.CaptureFixture[str]
) -> None:
    from lightning.pytorch.utilities._pytree import _tree_flatten

    with warnings.catch_warnings(record=True) as caught, caplog.at_level(logging.INFO):
        warnings.simplefilter("always")
        assert quiet_third_party()
        pl.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False)
        _tree_flatten(1)  # Lightning builds a torch LeafSpec: its FutureWarning
        warnings.warn_explicit(  # the same text from another module is not filtered
            "`isinstance(treespec, LeafSpec)` is deprecated", FutureWarning, "x.py", 1, "mine"
        )
    printed = caplog.text + "".join(capfd.readouterr())
    assert _noise_in(printed) == []
    assert "GPU available: False, used: False" in printed  # Lightning's other messages stay
    assert [(w.category, w.filename) for w in caught] == [(FutureWarning, "x.py")]


def test_debug_logging_filters_nothing(
    unfiltered: None, caplog: pytest.LogCaptureFixture, capfd: pytest.CaptureFixture[str]
) -> None:
    """``QUERYOCC_LOG=debug`` (the package logger at DEBUG): the libraries print what they print."""
    with caplog.at_level(logging.DEBUG, logger="queryocc_pl"), caplog.at_level(logging.INFO):
        assert not quiet_third_party()
        pl.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False)
    assert "💡 Tip: For seamless cloud logging" in caplog.text + "".join(capfd.readouterr())


@pytest.mark.usefixtures("unfiltered")
def test_a_fresh_wandb_run_starts_without_the_anonymous_and_git_root_warnings(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    from lightning.pytorch.loggers import WandbLogger

    save_dir = tmp_path / "outputs" / "demo"  # not there yet, as on a fresh clone
    logger = WandbLogger(project="queryocc", save_dir=str(save_dir), name="t", offline=True)
    prepare_wandb_loggers([logger])
    try:
        logger.experiment.log({"x": 1.0})
    finally:
        logger.experiment.finish()
    err = capfd.readouterr().err
    assert _noise_in(err) == [], err
    assert "wandb sync" in err  # wandb's own messages stay
    assert save_dir.is_dir()


@pytest.mark.usefixtures("unfiltered")
def test_the_demo_config_logs_progress_and_no_third_party_noise(
    simtown_root: Path,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    capfd: pytest.CaptureFixture[str],
) -> None:
    """``queryocc-cli fit --config configs/demo.yaml`` in-process (the console script's
    ``cli_main``), its WandbLogger offline, into an output folder that does not exist yet."""
    out = tmp_path / "outputs"
    args = ["fit", "--config", str(CONFIGS / "demo.yaml"), *demo_overrides(simtown_root, out)]
    args += ["--trainer.max_steps=2", "--trainer.limit_val_batches=0"]
    with (
        warnings.catch_warnings(record=True) as caught,
        caplog.at_level(logging.INFO, logger="queryocc_pl"),
    ):
        warnings.simplefilter("always")
        _, stdout = cli_in_process(args)
    progress = [r.getMessage() for r in caplog.records if r.name.endswith("progress_log")]
    assert len(progress) == 3, progress  # steps 1 and 2 (the first and the last), the end
    assert progress[0].startswith("train step 1/2 (50%), epoch 0: loss "), progress
    assert progress[1].startswith("train step 2/2 (100%), epoch 0: loss "), progress
    assert " samples/s, elapsed 0:" in progress[1]
    assert progress[1].endswith(", ETA 0:00:00")
    assert progress[2].startswith("training done at step 2/2 (100%) in "), progress
    captured = capfd.readouterr()
    printed = stdout + captured.out + captured.err + caplog.text
    noise = _noise_in(printed + "".join(str(w.message) for w in caught))
    assert noise == [], f"{noise}\n{printed[-3000:]}"
    assert any(ACTIONABLE in str(w.message) for w in caught)  # what a user can act on stays


@pytest.mark.slow
def test_the_console_script_prints_progress_lines_into_a_pipe_and_no_noise(
    simtown_root: Path, tmp_path: Path
) -> None:
    """``queryocc-cli fit`` as a SLURM job runs it: stdout and stderr are pipes, not terminals,
    and the progress bar is on (the config's default)."""
    overrides = [
        o for o in demo_overrides(simtown_root, tmp_path / "outputs") if "progress_bar" not in o
    ]
    args = ["fit", "--config", str(CONFIGS / "demo.yaml"), *overrides]
    result = run_cli([*args, "--trainer.max_steps=2", "--trainer.limit_val_batches=0"])
    assert result.returncode == 0, tail(result)
    err = result.stderr
    assert "INFO queryocc_pl.callbacks.progress_log: train step 1/2 (50%), epoch 0: loss " in err
    assert "INFO queryocc_pl.callbacks.progress_log: train step 2/2 (100%)" in err, tail(result)
    assert ", ETA 0:00:00" in err
    noise = _noise_in(result.stdout + err)
    assert noise == [], f"{noise}\n{tail(result)}"
    assert ACTIONABLE in err  # a warning the user can act on stays
    assert "GPU available: False, used: False" in result.stdout + err
