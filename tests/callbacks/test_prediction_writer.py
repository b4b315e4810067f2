"""OccupancyPredictionWriter's ``predict_report.json`` lists the tokens it wrote, the evidence
``queryocc-eval`` reconciles a prediction folder with."""

from __future__ import annotations

import json
from pathlib import Path

import lightning.pytorch as pl
import torch

from queryocc_pl.callbacks import OccupancyPredictionWriter
from queryocc_pl.evaluation.prediction import OccupancyPrediction


def _make_prediction(tokens: list[str], bad_tokens: list[str]) -> OccupancyPrediction:
    labels = torch.full((len(tokens), 200, 200, 16), 17, dtype=torch.uint8)
    return OccupancyPrediction(tokens=tokens, labels=labels, bad_tokens=bad_tokens)


def test_the_report_lists_the_written_tokens(tmp_path: Path) -> None:
    out = tmp_path / "pred"
    trainer = pl.Trainer(
        accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False
    )
    module = pl.LightningModule()
    writer = OccupancyPredictionWriter(output_dir=str(out))
    writer.on_predict_start(trainer, module)
    batches = [_make_prediction(["tokC", "tokA"], []), _make_prediction(["tokB"], ["tokBad"])]
    for i, prediction in enumerate(batches):
        writer.write_on_batch_end(trainer, module, prediction, None, None, i, 0)
    writer.on_predict_end(trainer, module)

    report = json.loads((out / "predict_report.json").read_text())
    assert report == {
        "num_samples": 3,
        "bad_samples": 1,
        "bad_tokens": ["tokBad"],
        "tokens": ["tokA", "tokB", "tokC"],  # sorted; the unreadable sample has no file
    }
    assert sorted(p.stem for p in out.glob("*.npz")) == report["tokens"]
