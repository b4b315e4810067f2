"""Run by ``torchrun`` from ``test_eval_bad_samples.py``: test then predict on 2 ranks, 3 samples
(rank 0: items 0 and 2, rank 1: item 1, which is unreadable), so the ranks run different numbers
of steps and rank 1 evaluates nothing.

Usage: ``torchrun --standalone --nproc_per_node=2 ddp_bad_samples_worker.py WEIGHTS OUT``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import lightning.pytorch as pl
import torch
from ops_bad_samples import BadSampleDataModule
from ops_synthetic import _make_network_config

from queryocc_pl.callbacks import OccupancyPredictionWriter
from queryocc_pl.model.lightning_module import QueryOccModule

if __name__ == "__main__":
    torch.set_num_threads(1)
    weights, out = Path(sys.argv[1]), Path(sys.argv[2])
    module = QueryOccModule(network=_make_network_config(), eval_chunk_size=320_000)
    module.load_state_dict(torch.load(weights, weights_only=True))
    trainer = pl.Trainer(
        accelerator="cpu",
        devices=2,
        strategy="ddp",
        default_root_dir=out,
        logger=pl.loggers.CSVLogger(out, name="ddp"),
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=[OccupancyPredictionWriter(output_dir=str(out / "preds"))],
    )
    datamodule = BadSampleDataModule(ids=[200, 201, 202], bad=[201])
    trainer.test(module, datamodule=datamodule)
    trainer.predict(module, datamodule=datamodule, return_predictions=False)
