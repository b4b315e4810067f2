"""Running the shipped configs through ``queryocc-cli``: the installed console script in a
subprocess where the process itself is the point (exit status, signals, torchrun), otherwise its
``cli_main`` in the test's process (the same parser, config files and callbacks, without ~7 s of
imports per run).

Only sizes and paths are overridden (the tiny session simtown, small query counts, outputs in a
tmp folder); callbacks, loggers, plugins and the trainer settings are the config's own.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any
from unittest import mock

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"
#: every subprocess gets a hard limit, so a deadlock fails the test instead of blocking CI
DEFAULT_TIMEOUT_S = 420


def console_script(name: str) -> str:
    """The installed console script beside this interpreter (``.venv/bin/<name>``)."""
    path = Path(sys.executable).parent / name
    if not path.is_file():
        raise FileNotFoundError(f"{path}: console script not installed (pip install -e .)")
    return str(path)


def demo_overrides(data_root: Path, out: Path) -> list[str]:
    """``configs/demo.yaml`` on a tiny simtown with outputs under ``out``."""
    return [
        f"--data.init_args.dataroot={data_root}",
        "--data.init_args.prepare_simtown=null",  # the test's own world is there already
        "--data.init_args.supervision.n_queries=4096",
        "--data.init_args.supervision.points_per_frame=2000",
        f"--trainer.default_root_dir={out}",
        f"--trainer.logger.init_args.save_dir={out}",
        "--trainer.enable_progress_bar=false",
        "--trainer.enable_model_summary=false",
    ]


def run_cli(
    args: list[str],
    timeout_s: float = DEFAULT_TIMEOUT_S,
    env: dict[str, str] | None = None,
    script: str = "queryocc-cli",
    cwd: Path = REPO,
    file_size_limit_bytes: int | None = None,
) -> subprocess.CompletedProcess[str]:
    """``<script> ARGS`` in ``cwd`` (the repository root), offline, with a timeout; with
    ``file_size_limit_bytes``, under that ``RLIMIT_FSIZE`` (``ulimit -f``)."""
    full_env = {
        **os.environ,
        "WANDB_MODE": "offline",
        "HF_HUB_OFFLINE": "1",
        "OMP_NUM_THREADS": "1",
        "GLOO_SOCKET_IFNAME": os.environ.get("GLOO_SOCKET_IFNAME", "lo"),
        **(env or {}),
    }
    return subprocess.run(
        [console_script(script), *args],
        cwd=cwd,
        env=full_env,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        preexec_fn=None
        if file_size_limit_bytes is None
        else _limit_file_size(file_size_limit_bytes),
    )


def _limit_file_size(limit_bytes: int) -> Any:
    """A ``preexec_fn`` setting the child's ``RLIMIT_FSIZE``."""

    def limit() -> None:
        import resource

        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return limit


def demo_csv_args(data_root: Path, out: Path) -> list[str]:
    """``configs/demo.yaml`` on a tiny simtown, logging to CSV under ``out`` (readable logged
    values)."""
    return [
        "--config",
        str(CONFIGS / "demo.yaml"),
        *demo_overrides(data_root, out),
        "--trainer.logger=lightning.pytorch.loggers.CSVLogger",
        f"--trainer.logger.init_args.save_dir={out}",
    ]


def cli_in_process(args: list[str]) -> tuple[Any, str]:
    """``queryocc-cli ARGS`` in this process (``cli_main``, what the console script calls): the
    CLI object and what the run printed to stdout."""
    from queryocc_pl.cli.main import cli_main

    out = io.StringIO()
    # sys.argv as the console script sees it (LightningCLI warns about pytest's own arguments)
    with mock.patch.object(sys, "argv", ["queryocc-cli"]), contextlib.redirect_stdout(out):
        cli = cli_main(args)
    return cli, out.getvalue()


def fit_one_step(data_root: Path, out: Path) -> Path:
    """``queryocc-cli fit`` of the demo config for one step (no sanity check), in-process; its
    checkpoint (the suite shares one: the ``demo_checkpoint`` session fixture)."""
    cli_in_process(
        [
            "fit",
            *demo_csv_args(data_root, out),
            "--trainer.max_steps=1",
            "--trainer.num_sanity_val_steps=0",
        ]
    )
    (checkpoint,) = out.rglob("last*.ckpt")
    return checkpoint


def run_torchrun(args: list[str], timeout_s: float = 240) -> subprocess.CompletedProcess[str]:
    """``torchrun --standalone --nproc_per_node=2 ARGS`` (2 CPU processes, gloo on loopback),
    with this folder on ``PYTHONPATH`` so workers import the test helpers by class path."""
    import pytest

    torchrun = Path(sys.executable).parent / "torchrun"
    if not torchrun.is_file():
        pytest.skip("torchrun is not installed beside the interpreter")
    here = Path(__file__).parent
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(here), os.environ.get("PYTHONPATH", "")]),
        "OMP_NUM_THREADS": "1",
        "WANDB_MODE": "offline",
        "GLOO_SOCKET_IFNAME": os.environ.get("GLOO_SOCKET_IFNAME", "lo"),
    }
    return subprocess.run(
        [str(torchrun), "--standalone", "--nproc_per_node=2", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def tail(result: subprocess.CompletedProcess[str], n: int = 4000) -> str:
    return f"exit {result.returncode}\n--- stderr ---\n{result.stderr[-n:]}\n--- stdout ---\n{result.stdout[-n:]}"


#: stderr lines of a started run that are its log, not an error's: Lightning's start-up records
#: (seed, accelerators) and the package's progress records
RUN_LOG_LINE = re.compile(
    r"^(?:Seed set to |GPU available: |TPU available: |HPU available: |INFO queryocc_pl\.|"
    r"`Trainer\.(?:fit|validate|test|predict)` stopped)"
)
#: at most this many stderr lines for an input error (the message, the debug hint)
MAX_ERROR_LINES = 5


def assert_input_error(result: subprocess.CompletedProcess[str], prog: str, *expected: str) -> str:
    """A console script's input error: exit 2, no traceback, at most :data:`MAX_ERROR_LINES`
    lines of stderr besides the run's log records, one ``PROG: error: ...`` line holding each of
    ``expected``; that line."""
    assert result.returncode == 2, tail(result)
    assert "Traceback" not in result.stderr, tail(result)
    lines = [line for line in result.stderr.strip().splitlines() if not RUN_LOG_LINE.match(line)]
    assert len(lines) <= MAX_ERROR_LINES, tail(result)
    errors = [line for line in lines if line.startswith(prog) and ": error" in line]
    assert len(errors) == 1, tail(result)
    for text in expected:
        assert text in errors[0], tail(result)
    return errors[0]


def demo_step_args(subcommand: str, data_root: Path, out: Path, *extra: str) -> list[str]:
    """``queryocc-cli SUBCOMMAND`` of the demo config on ``data_root`` (CSV logger under
    ``out``); ``fit`` runs one step without validation. ``log_every_n_steps`` 1: a tiny world's
    few batches would draw Lightning's logging-interval warning onto stderr."""
    args = [subcommand, *demo_csv_args(data_root, out), "--trainer.log_every_n_steps=1"]
    if subcommand == "fit":
        args += [
            "--trainer.max_steps=1",
            "--trainer.limit_val_batches=0",
            "--trainer.num_sanity_val_steps=0",
        ]
    return [*args, *extra]
