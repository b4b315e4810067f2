"""The docker targets: `make -n docker-train` prints the documented build and run commands, and
the image installs docker/requirements.lock with --no-deps beside the base image's torch."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]


def _make_dry_run(**variables: str) -> list[str]:
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    args = [f"{k}={v}" for k, v in variables.items()]
    # `make test` runs this test inside make: drop the parent's make variables so the dry run
    # prints only its own recipe (no "Entering directory" lines, no inherited flags).
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS")}
    out = subprocess.run(
        ["make", "--no-print-directory", "-n", "docker-train", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        env=env,
    ).stdout
    return [" ".join(line.split()) for line in out.replace("\\\n", " ").splitlines()]


def test_make_n_docker_train_prints_build_and_run_lines() -> None:
    lines = _make_dry_run(
        CONFIG="configs/demo.yaml", DATA="/srv/data", OUT="/srv/out", ARGS="--trainer.devices=2"
    )
    assert lines[0] == (
        "docker build -f docker/Dockerfile --build-arg "
        "BASE_IMAGE=pytorch/pytorch:2.9.1-cuda12.8-cudnn9-runtime -t queryocc:latest ."
    )
    assert lines[1] == "mkdir -p /srv/out"
    assert lines[2] == (
        "docker run --rm --gpus all --ipc=host --shm-size 16g -e WANDB_MODE -e WANDB_API_KEY "
        "-v /srv/data:/workspace/queryocc/data:ro -v /srv/out:/workspace/queryocc/outputs "
        "queryocc:latest fit --config configs/demo.yaml --trainer.devices=2"
    )


def test_operations_doc_shows_the_same_commands() -> None:
    doc = " ".join((ROOT / "README.md").read_text().replace("\\\n", " ").split())
    lines = _make_dry_run(
        CONFIG="configs/queryocc.yaml", DATA="/srv/queryocc-data", OUT="/srv/queryocc-out"
    )
    assert lines[0] in doc
    assert lines[2].strip() in doc
    assert "make docker-train CONFIG=configs/queryocc.yaml DATA=" in doc


def test_image_installs_the_lock_and_keeps_the_base_torch() -> None:
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    assert (
        "pip install --no-deps --find-links /tmp/wheels -r docker/requirements.lock" in dockerfile
    )
    assert "pip check" in dockerfile
    assert "pip install --no-deps -e ." in dockerfile
    assert 'ENTRYPOINT ["queryocc-cli"]' in dockerfile
    for name in ("requirements.lock", "base-image.txt", "av2_headless.py", "image_check.py"):
        assert f"docker/{name}" in dockerfile
        assert (ROOT / "docker" / name).is_file()
