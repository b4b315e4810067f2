"""``--ckpt_path best`` in a new process (:func:`best_checkpoint`): the run's best checkpoint from
the real ``ModelCheckpoint`` state its files hold, also when ``last.ckpt``'s record is one
validation old (written at the step's end, before the validation that replaced the best)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from lightning.pytorch.callbacks import ModelCheckpoint

from queryocc_pl.cli.run_folders import best_checkpoint


def _write(path: Path, step: int, best: Path | None, score: float | None, mode: str) -> Path:
    """A checkpoint file whose monitoring callback records ``best`` with ``score``."""
    callback = ModelCheckpoint(
        dirpath=path.parent, monitor="val/RayIoU", mode=mode, filename="best-{step}"
    )
    callback.best_model_path = "" if best is None else str(best)
    callback.best_model_score = None if score is None else torch.tensor(score)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"global_step": step, "callbacks": {callback.state_key: callback.state_dict()}}
    torch.save(state, path)
    return path


@pytest.mark.parametrize("mode", ["max", "min"])
def test_a_stale_record_in_last_gives_the_newer_best(tmp_path: Path, mode: str) -> None:
    """The demo's case: validations at 500 and 1000, ``save_top_k: 1``; last.ckpt written at
    step 1000 before its validation still names best-step=500, which that validation deleted."""
    folder = tmp_path / "run" / "checkpoints"
    better, worse = (0.18, 0.10) if mode == "max" else (0.10, 0.18)
    old = folder / "best-step=500.ckpt"  # named by last, gone
    new = _write(folder / "best-step=1000.ckpt", 1000, folder / "best-step=1000.ckpt", better, mode)
    last = _write(folder / "last.ckpt", 1000, old, worse, mode)
    assert best_checkpoint(last) == new


@pytest.mark.parametrize("mode", ["max", "min"])
def test_the_best_score_among_kept_checkpoints_wins(tmp_path: Path, mode: str) -> None:
    """``save_top_k`` > 1: last names an existing, older best; a later, better one exists."""
    folder = tmp_path / "checkpoints"
    scores = (
        {500: 0.12, 1000: 0.17, 1500: 0.15} if mode == "max" else {500: 0.3, 1000: 0.1, 1500: 0.2}
    )
    files = {}
    best_so_far: tuple[float, Path] | None = None
    for step, score in scores.items():
        path = folder / f"best-step={step}.ckpt"
        if best_so_far is None or (score > best_so_far[0]) == (mode == "max"):
            best_so_far = (score, path)
        files[step] = _write(path, step, best_so_far[1], best_so_far[0], mode)
    # last written at step 1000 before that validation: it still names 500
    last = _write(folder / "last.ckpt", 1500, files[500], scores[500], mode)
    assert best_checkpoint(last) == files[1000]


def test_the_recorded_best_beside_a_moved_last_and_none_without_validation(
    tmp_path: Path,
) -> None:
    moved = tmp_path / "moved" / "checkpoints"
    best = _write(moved / "best-step=4.ckpt", 4, Path("/gone/run/best-step=4.ckpt"), 0.2, "max")
    last = _write(moved / "last.ckpt", 6, Path("/gone/run/best-step=4.ckpt"), 0.2, "max")
    assert best_checkpoint(last) == best
    fresh = _write(tmp_path / "fresh" / "last.ckpt", 3, None, None, "max")
    assert best_checkpoint(fresh) is None
