"""Test-wide settings: offline wandb / hub, one thread per test process (CI has 2 cores)."""

from __future__ import annotations

import os

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch

torch.set_num_threads(1)


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def simtown_root(tmp_path_factory: pytest.TempPathFactory):
    """A tiny simtown (2 scenes x 4 keyframes at 160x90, scene-0001 is val), made once per session."""
    from queryocc_pl.sim.cli import main as sim_main

    root = tmp_path_factory.mktemp("simtown")
    args = [
        "--out",
        str(root),
        "--scenes",
        "2",
        "--frames",
        "4",
        "--seed",
        "3",
        "--val-scenes",
        "1",
    ]
    assert sim_main([*args, "--image-size", "160", "90", "--workers", "1"]) == 0
    return root
