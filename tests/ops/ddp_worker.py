"""Run by ``torchrun`` from ``test_ddp.py``: ``queryocc-cli fit`` then ``test`` in one launch.

Usage: ``torchrun --standalone --nproc_per_node=2 ddp_worker.py CONFIG``. One launch saves a
second interpreter start per rank (most of the test's time on 2 cores).
"""

from __future__ import annotations

import sys

import torch

from queryocc_pl.cli.main import cli_main

if __name__ == "__main__":
    torch.set_num_threads(1)
    config = sys.argv[1]
    fit = cli_main(["fit", "--config", config])
    last = fit.trainer.checkpoint_callback.last_model_path
    cli_main(["test", "--config", config, f"--ckpt_path={last}"])
