"""A demo run killed with SIGKILL after a checkpoint and resumed with ``--ckpt_path last`` ends with
exactly the weights of an uninterrupted run (every tensor: parameters, buffers, optimiser state),
in the same run folder and the same wandb run, through the installed ``queryocc-cli`` and the
shipped ``configs/demo.yaml`` (a second LastCheckpoint, every 2 steps, its sizes shrunk; ``slow``,
in ``make test-all``). And ``AtomicCheckpointIO``: a process killed while writing leaves the previous checkpoint."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch
from shipped_runs import (
    CONFIGS,
    DEFAULT_TIMEOUT_S,
    cli_in_process,
    console_script,
    demo_overrides,
    run_cli,
    tail,
)

MAX_STEPS = 8


def _args(data_root: Path, out: Path) -> list[str]:
    return [
        "fit",
        "--config",
        str(CONFIGS / "demo.yaml"),
        *demo_overrides(data_root, out),
        f"--trainer.max_steps={MAX_STEPS}",
        "--trainer.val_check_interval=4",
        "--trainer.limit_val_batches=1",
        # beside the config's LastCheckpoint (every 100 steps), one every 2 steps here (the
        # config's last callback is the prediction writer, so it is appended, not overridden)
        "--trainer.callbacks+=queryocc_pl.callbacks.LastCheckpoint",
        "--trainer.callbacks.every_n_train_steps=2",
    ]


def _runs(out: Path) -> list[Path]:
    return sorted(p for p in (out / "queryocc").glob("*") if p.is_dir())


def _load(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def _kill_after_first_checkpoint(args: list[str], out: Path) -> int:
    """Start a fit, SIGKILL it as soon as its first ``last.ckpt`` exists; the saved step."""
    env = {**os.environ, "WANDB_MODE": "offline", "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    log = (out.parent / "killed.log").open("w")
    proc = subprocess.Popen(
        [console_script("queryocc-cli"), *args], env=env, stdout=log, stderr=subprocess.STDOUT
    )
    deadline = time.monotonic() + DEFAULT_TIMEOUT_S
    try:
        while not list(out.glob("queryocc/*/checkpoints/last.ckpt")):
            assert proc.poll() is None, (out.parent / "killed.log").read_text()[-3000:]
            assert time.monotonic() < deadline, "no checkpoint before the timeout"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=60) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    (last,) = out.glob("queryocc/*/checkpoints/last.ckpt")
    return int(_load(last)["global_step"])


@pytest.mark.slow
def test_sigkill_then_resume_ends_equal_to_an_uninterrupted_run(
    simtown_root: Path, tmp_path: Path
) -> None:
    reference_out = tmp_path / "reference"
    reference = run_cli(_args(simtown_root, reference_out))
    assert reference.returncode == 0, tail(reference)

    out = tmp_path / "killed"
    killed_at = _kill_after_first_checkpoint(_args(simtown_root, out), out)
    assert 2 <= killed_at < MAX_STEPS
    (run,) = _runs(out)

    resumed = run_cli([*_args(simtown_root, out), "--ckpt_path", "last"])
    assert resumed.returncode == 0, tail(resumed)
    assert f"resuming run '{run.name}' at step {killed_at}" in resumed.stderr
    assert _runs(out) == [run]  # the same run folder, not a new wandb id
    # both wandb processes logged to the same run id (offline-run-<time>-<id>)
    assert len(list((out / "wandb").glob(f"offline-run-*-{run.name}"))) == 2

    (ref_run,) = _runs(reference_out)
    want = _load(ref_run / "checkpoints" / "last.ckpt")
    got = _load(run / "checkpoints" / "last.ckpt")
    assert want["global_step"] == got["global_step"] == MAX_STEPS
    assert want["state_dict"].keys() == got["state_dict"].keys()
    for name, tensor in want["state_dict"].items():
        assert torch.equal(tensor, got["state_dict"][name]), name  # buffers included
    want_opt, got_opt = want["optimizer_states"][0], got["optimizer_states"][0]
    assert want_opt["param_groups"] == got_opt["param_groups"]
    for index, state in want_opt["state"].items():
        for key, value in state.items():
            assert torch.equal(value, got_opt["state"][index][key]), (index, key)
    assert want["lr_schedulers"] == got["lr_schedulers"]
    # validation after the resume scored as in the reference: the same best checkpoint is kept
    best = sorted(p.name for p in (run / "checkpoints").glob("best-*.ckpt"))
    assert best
    if killed_at < 4:  # killed before the first validation (step 4)
        assert best == sorted(p.name for p in (ref_run / "checkpoints").glob("best-*.ckpt"))

    # `fit && test --ckpt_path best`: a new process finds the run's best checkpoint
    test = run_cli(
        [
            "test",
            "--config",
            str(CONFIGS / "demo.yaml"),
            *demo_overrides(simtown_root, out),
            "--trainer.limit_test_batches=1",
            "--ckpt_path",
            "best",
        ]
    )
    assert test.returncode == 0, tail(test)
    assert f"test: best checkpoint {run / 'checkpoints' / best[-1]}" in test.stderr


def test_resume_without_a_previous_run_starts_a_new_one(
    simtown_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "fresh"
    cli_in_process(
        [
            "fit",
            "--config",
            str(CONFIGS / "demo.yaml"),
            *demo_overrides(simtown_root, out),
            "--trainer.max_steps=1",
            "--trainer.limit_val_batches=0",
            "--ckpt_path",
            "last",
        ]
    )
    err = capsys.readouterr().err
    assert "no last*.ckpt under" in err
    assert "starting a new run" in err
    (run,) = _runs(out)
    # LastCheckpoint also writes at the end of training (step 1 is no multiple of 100)
    assert _load(run / "checkpoints" / "last.ckpt")["global_step"] == 1


_WRITER = textwrap.dedent(
    """
    import os, signal, sys, torch
    from queryocc_pl.callbacks import AtomicCheckpointIO

    path, mode = sys.argv[1], sys.argv[2]
    io = AtomicCheckpointIO()
    if mode == "kill":
        real_save = torch.save

        def save_then_die(obj, f, *args, **kwargs):
            with open(f, "wb") as handle:
                handle.write(b"PK\\x03\\x04 half a checkpoint")
                handle.flush()
            os.kill(os.getpid(), signal.SIGKILL)

        torch.save = save_then_die
    io.save_checkpoint({"global_step": 7 if mode == "kill" else 3, "w": torch.ones(3)}, path)
    """
)


@pytest.mark.slow
def test_a_kill_during_the_checkpoint_write_leaves_the_previous_checkpoint(
    tmp_path: Path,
) -> None:
    path = tmp_path / "checkpoints" / "last.ckpt"
    old_umask = os.umask(0o022)
    try:
        write = [sys.executable, "-c", _WRITER, str(path)]
        subprocess.run([*write, "ok"], check=True, timeout=120)
        assert _load(path)["global_step"] == 3
        assert path.stat().st_mode & 0o777 == 0o644  # the umask, not mkstemp's 0600
        killed = subprocess.run([*write, "kill"], timeout=120)
        assert killed.returncode == -signal.SIGKILL
    finally:
        os.umask(old_umask)
    assert _load(path)["global_step"] == 3  # never a truncated "last"
    leftovers = [p.name for p in path.parent.iterdir() if p != path]
    assert all(name.startswith(".last.ckpt.") for name in leftovers), leftovers


@pytest.mark.parametrize(
    "config", ["demo.yaml", "demo-mixed.yaml", "queryocc.yaml", "queryocc_plus.yaml"]
)
def test_every_shipped_config_resumes_its_newest_run(config: str, tmp_path: Path) -> None:
    """``last`` resolves over the config's own runs (logger, save_dir, project) and picks the
    newest; the resumed fit gets that run's logger version (the wandb id)."""
    import yaml

    from queryocc_pl.cli.run_folders import find_last_checkpoint, run_folders

    trainer = yaml.safe_load((CONFIGS / config).read_text())["trainer"]
    logger = trainer["logger"]["init_args"]
    assert trainer["logger"]["class_path"].endswith("WandbLogger")
    every = [
        c["init_args"]["every_n_train_steps"]
        for c in trainer["callbacks"]
        if c["class_path"] == "queryocc_pl.callbacks.LastCheckpoint"
    ]
    assert every
    assert every[0] <= (100 if config.startswith("demo") else 2000)
    assert {"class_path": "queryocc_pl.callbacks.AtomicCheckpointIO"} in trainer["plugins"]
    logger["save_dir"] = str(tmp_path / logger["save_dir"])
    folders = run_folders(trainer)
    assert folders.root == Path(logger["save_dir"]) / logger["project"]
    assert folders.version_key == "id"
    assert find_last_checkpoint(folders) is None
    for i, run_id in enumerate(["older", "newer"]):
        ckpt = folders.root / run_id / "checkpoints" / "last.ckpt"
        ckpt.parent.mkdir(parents=True)
        ckpt.write_bytes(b"x")
        os.utime(ckpt, (1_000_000 + i, 1_000_000 + i))
    (folders.root / "other" / "checkpoints").mkdir(parents=True)  # a run killed before step N
    found = find_last_checkpoint(folders)
    assert found is not None
    assert found.version == "newer"
    assert found.path == folders.root / "newer" / "checkpoints" / "last.ckpt"
