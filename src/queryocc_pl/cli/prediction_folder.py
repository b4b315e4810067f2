"""The folder of predictions that ``queryocc-eval`` (and ``queryocc-eval lidarseg``) scores, and
the index of the ground-truth folder it scores them against.

Which files are scored, so that no stale, missing or ambiguous file changes a result unnoticed:

* **Files.** One ``<sample_token>.npz`` per sample. Hidden names are skipped (the temporary files
  of an atomic write, ``.<token>.npz.*.tmp.npz``), and so are the other files the writer
  puts beside them (``<token>_top.png``, ``<token>_cam.png``, ``predict_report.json``). A second
  file of a sample's name with another extension (``<token>.npy``, ``<token>.npz.bak``...) is
  refused: it is another prediction of the same sample, and which one counts would be a guess.
* **Reconciliation.** ``predict_report.json`` (written by ``queryocc-cli predict``'s
  :class:`~queryocc_pl.callbacks.OccupancyPredictionWriter`) lists the ``tokens`` it wrote. A
  listed token without its file (*missing*: deleted, or a copy cut short) or a file whose token
  it does not list (*extra*: left over from an earlier run into the same folder) is an error.
  With ``--allow-report-mismatch`` it is a warning instead, the listed files that exist are
  scored, and the metrics report records both lists (``source.reconciliation``). A report
  without ``tokens`` (an older version) or no report (a submission made elsewhere) cannot be
  reconciled: a warning says so and every file found is scored.

Errors are :class:`EvaluationInputError`, which the commands print as one line and exit 2.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from queryocc_pl.classes import OCC3D_FREE_ID
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID
from queryocc_pl.metrics.report import PREDICT_REPORT_NAME

log = logging.getLogger(__name__)

#: The extension of a prediction file.
PREDICTION_SUFFIX: Final[str] = ".npz"
#: The flag that turns a folder/report mismatch into a warning.
ALLOW_MISMATCH_FLAG: Final[str] = "--allow-report-mismatch"
_EXAMPLES: Final[int] = 5  # tokens named in a message
#: The keys a prediction ``.npz`` may hold its (200, 200, 16) Occ3D ids under.
PRED_KEYS: tuple[str, ...] = ("pred", "arr_0", "semantics")


class EvaluationInputError(ValueError):
    """A prediction, ground-truth or origins file is missing, malformed or ambiguous."""


def examples(tokens: list[str]) -> str:
    """The first few of ``tokens``, comma-separated, ``...`` when there are more."""
    return ", ".join(tokens[:_EXAMPLES]) + (", ..." if len(tokens) > _EXAMPLES else "")


def index_predictions(pred_dir: Path) -> dict[str, Path]:
    """sample token -> prediction path, from ``pred_dir/<token>.npz`` (hidden files skipped).

    Raises:
        EvaluationInputError: not a folder, no ``.npz`` in it, or a sample with a second file
            ``<token>.<ext>`` beside its ``<token>.npz``.
    """
    if not pred_dir.is_dir():
        raise EvaluationInputError(f"--pred-dir {pred_dir}: not a folder")
    # Hidden names are temp files of an atomic write (``.<token>.npz.*.tmp.npz``), not samples.
    names = sorted(p.name for p in pred_dir.iterdir() if not p.name.startswith("."))
    index = {
        name.removesuffix(PREDICTION_SUFFIX): pred_dir / name
        for name in names
        if name.endswith(PREDICTION_SUFFIX) and (pred_dir / name).is_file()
    }
    if not index:
        raise EvaluationInputError(f"--pred-dir {pred_dir}: no <sample_token>.npz files found")
    for name in names:
        # every "<prefix>.<rest>" split of the name: <token>.npy, <token>.npz.bak, ...
        cuts = [i for i, char in enumerate(name) if char == "."]
        token = next((name[:i] for i in cuts if name[:i] in index), None)
        if token is not None and pred_dir / name != index[token]:
            raise EvaluationInputError(
                f"{pred_dir / name}: a second file of sample {token} beside {index[token].name}; "
                "queryocc-eval reads <sample_token>.npz only and will not guess which one is "
                "the prediction: remove or move one of them"
            )
    unread = [name for name in names if name.endswith(".npy")]
    if unread:
        log.warning(
            "%d .npy file(s) in %s are not read (predictions are <sample_token>.npz), e.g. %s",
            len(unread),
            pred_dir,
            examples(unread),
        )
    return index


@dataclass(frozen=True)
class PredictReport:
    """A prediction folder's ``predict_report.json``.

    Attributes:
        path: the file.
        bad_tokens: samples ``predict`` could not read (they have no file).
        tokens: the samples it wrote a file for; None for a report of an older version, which
            did not list them.
    """

    path: Path
    bad_tokens: list[str]
    tokens: list[str] | None


def _token_list(raw: dict[str, Any], key: str, path: Path) -> list[str]:
    value = raw[key]
    if not isinstance(value, list) or not all(isinstance(t, str) for t in value):
        raise EvaluationInputError(f"{path}: {key} must be a list of sample tokens")
    return value


def read_predict_report(pred_dir: Path) -> PredictReport | None:
    """``pred_dir/predict_report.json``, or None when the folder has none.

    Raises:
        EvaluationInputError: the file is not a predict report (no ``bad_tokens``, or
            ``bad_tokens`` / ``tokens`` that are not lists of tokens).
    """
    path = pred_dir / PREDICT_REPORT_NAME
    if not path.is_file():
        return None
    try:
        raw = json.loads(path.read_text())
        bad_tokens = _token_list(raw, "bad_tokens", path)
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise EvaluationInputError(f"{path}: not a predict report ({error!r})") from error
    tokens = _token_list(raw, "tokens", path) if "tokens" in raw else None
    return PredictReport(path=path, bad_tokens=bad_tokens, tokens=tokens)


@dataclass(frozen=True)
class PredictionFolder:
    """The files of a prediction folder that are scored, and how they were chosen.

    Attributes:
        pred_dir: the folder.
        files: sample token -> ``<token>.npz``, the files to score (token order).
        report: the folder's ``predict_report.json``, None without one.
        bad_tokens: the report's unreadable samples (none without a report).
        missing: tokens the report lists without a file; None when not reconciled.
        extra: files the report does not list (not scored); None when not reconciled.
    """

    pred_dir: Path
    files: dict[str, Path]
    report: Path | None
    bad_tokens: list[str]
    missing: list[str] | None
    extra: list[str] | None

    def source_fields(self) -> dict[str, Any]:
        """The metrics report's record of what was scored: ``predict_report`` (path or null),
        ``reconciliation`` (``{"missing": [...], "extra": [...]}``, null when the folder could not
        be reconciled) and ``scored_tokens`` (sorted)."""
        reconciliation = None
        if self.missing is not None and self.extra is not None:
            reconciliation = {"missing": self.missing, "extra": self.extra}
        return {
            "predict_report": str(self.report) if self.report is not None else None,
            "reconciliation": reconciliation,
            "scored_tokens": sorted(self.files),
        }


def open_prediction_folder(pred_dir: Path, allow_report_mismatch: bool = False) -> PredictionFolder:
    """Index ``pred_dir`` and reconcile it with its ``predict_report.json`` (module docstring).

    Args:
        pred_dir: the folder of ``<token>.npz``.
        allow_report_mismatch: score the listed files that exist, with a warning, when the
            folder and the report disagree (else an error).

    Raises:
        EvaluationInputError: an unreadable or ambiguous folder, a malformed report, a mismatch
            without ``allow_report_mismatch``, or no listed file at all.
    """
    files = index_predictions(pred_dir)
    report = read_predict_report(pred_dir)
    if report is None:
        log.warning(
            "queryocc-eval: no %s in %s: scoring all %d <sample_token>.npz file(s) found "
            "(the folder is not reconciled with a predict run)",
            PREDICT_REPORT_NAME,
            pred_dir,
            len(files),
        )
        return PredictionFolder(pred_dir, files, None, [], None, None)
    if report.tokens is None:
        log.warning(
            "queryocc-eval: %s lists no tokens (written by an older version): the folder cannot "
            "be reconciled with it; scoring all %d <sample_token>.npz file(s) found",
            report.path,
            len(files),
        )
        return PredictionFolder(pred_dir, files, report.path, report.bad_tokens, None, None)
    listed = set(report.tokens)
    missing = sorted(listed - set(files))
    extra = sorted(set(files) - listed)
    if missing or extra:
        found = _mismatch(missing, extra, report.path)
        if not allow_report_mismatch:
            raise EvaluationInputError(
                f"{found}; predict into an empty folder, or remove the extra files, or pass "
                f"{ALLOW_MISMATCH_FLAG} to score only the listed files that exist"
            )
        log.warning("queryocc-eval: %s; scoring the listed files that exist", found)
    scored = {token: path for token, path in files.items() if token in listed}
    if not scored:
        raise EvaluationInputError(
            f"{report.path}: none of the {len(listed)} token(s) it lists has a file in {pred_dir}"
        )
    return PredictionFolder(pred_dir, scored, report.path, report.bad_tokens, missing, extra)


def _mismatch(missing: list[str], extra: list[str], report: Path) -> str:
    """What differs between a folder and its report, in words."""
    parts = []
    if missing:
        parts.append(
            f"{len(missing)} listed sample(s) have no <sample_token>.npz (missing: deleted or "
            f"not copied), e.g. {examples(missing)}"
        )
    if extra:
        parts.append(
            f"{len(extra)} <sample_token>.npz file(s) are not listed (extra: stale files of an "
            f"earlier run?), e.g. {examples(extra)}"
        )
    return f"the prediction folder does not match {report}: " + "; ".join(parts)


def add_reconcile_argument(parser: argparse.ArgumentParser) -> None:
    """``--allow-report-mismatch`` on a ``queryocc-eval`` parser."""
    parser.add_argument(
        ALLOW_MISMATCH_FLAG,
        action="store_true",
        help=f"when --pred-dir and its {PREDICT_REPORT_NAME} disagree (listed samples without a "
        "file, files it does not list), warn and score the listed files that exist instead of "
        "failing; the metrics report records both lists (source.reconciliation)",
    )


def _prediction_array(path: Path, files: list[str], data: Any) -> tuple[str, np.ndarray]:
    """The one prediction array of an open ``.npz`` and its key: several of :data:`PRED_KEYS`
    are accepted only when they hold the same array."""
    keys = [k for k in PRED_KEYS if k in files]
    if not keys:
        raise EvaluationInputError(
            f"{path}: expected one of the keys {list(PRED_KEYS)}, found {files}"
        )
    array = data[keys[0]]
    for other in keys[1:]:
        if not np.array_equal(data[other], array):
            raise EvaluationInputError(
                f"{path}: keys {keys[0]!r} and {other!r} hold different predictions; keep one "
                "(queryocc-eval will not guess which one is scored)"
            )
    return keys[0], array


def load_prediction(path: Path) -> np.ndarray:
    """uint8 (200, 200, 16) Occ3D ids from a prediction ``.npz``."""
    try:
        with np.load(path, allow_pickle=False) as data:
            key, array = _prediction_array(path, list(data.files), data)
    except EvaluationInputError:
        raise
    except Exception as error:
        raise EvaluationInputError(f"{path}: not a readable .npz file ({error})") from error
    shape = tuple(OCC3D_GRID.shape)
    if array.shape != shape:
        raise EvaluationInputError(
            f"{path}: key {key!r} has shape {array.shape}, expected {shape} "
            "(Occ3D ids indexed [x, y, z]; other shapes are not reshaped)"
        )
    if array.dtype.kind not in "ui":
        raise EvaluationInputError(
            f"{path}: key {key!r} has dtype {array.dtype}, expected integer Occ3D ids (uint8)"
        )
    if array.min() < 0 or array.max() > OCC3D_FREE_ID:
        raise EvaluationInputError(
            f"{path}: key {key!r} holds values in [{array.min()}, {array.max()}], "
            f"expected Occ3D ids 0..{OCC3D_FREE_ID}"
        )
    return array.astype(np.uint8)


def index_ground_truth(gt_root: Path) -> dict[str, Path]:
    """sample token -> ``labels.npz`` path, from ``gt_root/<scene>/<token>/labels.npz``.

    Raises:
        EvaluationInputError: not a folder, no labels file, or a token under two scenes (both
            paths named: which one is the ground truth would be a guess).
    """
    if not gt_root.is_dir():
        raise EvaluationInputError(f"--gt-root {gt_root}: not a folder")
    index: dict[str, Path] = {}
    for path in sorted(gt_root.glob("*/*/labels.npz")):
        token = path.parent.name
        if token in index:
            raise EvaluationInputError(
                f"--gt-root {gt_root}: sample {token} has two ground truths, {index[token]} and "
                f"{path}; keep the one of its scene"
            )
        index[token] = path
    if not index:
        raise EvaluationInputError(
            f"--gt-root {gt_root}: no <scene>/<sample_token>/labels.npz files found"
        )
    return index
