"""The Occ3D metrics report: one dict, one JSON file, one table, for every command that scores.

``queryocc-cli test`` (``test_metrics.json``) and ``queryocc-eval --out`` build the report with
:func:`build_metrics_report` and write it with :func:`write_metrics_report`, so both files have
the same keys for the same metrics; :func:`format_report` prints it, and the LightningModule logs
:func:`loggable_scalars` of the validation and test reports.

The report's keys, in this order:

* ``protocol``: ``occ3d`` or ``self_supervised`` (:mod:`queryocc_pl.metrics.occupancy_iou`).
* ``num_samples``: samples scored (all ranks); ``bad_samples`` / ``bad_tokens``: samples left
  out because they could not be read (``on_bad_sample: skip``; for ``queryocc-eval`` those listed
  by the prediction folder's ``predict_report.json``, none without one).
* ``mIoU``, ``mIoU_dynamic``, ``IoU_geo`` (:data:`VOXEL_KEYS`) and ``RayIoU``, ``RayIoU@1``,
  ``RayIoU@2``, ``RayIoU@4``, ``RayIoU_dynamic``, ``RayIoU_geo`` (:data:`RAY_KEYS`): fractions.
* ``per_class``: Occ3D class name -> ``{"IoU", "RayIoU@1", "RayIoU@2", "RayIoU@4"}`` for every
  class 0..17 (``free`` has no RayIoU); a class the protocol does not score is null.
* ``source``: what was scored, per command: ``{"command": "test", "occ_threshold"}`` or
  ``{"command": "eval", "pred_dir", "gt_root", "num_ground_truth", "predict_report",
  "reconciliation", "scored_tokens"}`` (:mod:`queryocc_pl.cli.evaluate`).
* ``threshold_sweep`` (``test`` with ``model.init_args.threshold_sweep`` only):
  ``{"by": "RayIoU", "best_threshold", "rows": [{"threshold", "RayIoU", "mIoU", ...}]}``
  (:mod:`queryocc_pl.metrics.threshold_sweep`).
* ``depth`` (``test`` only, every dataset, Occ3D labels or not): ``{"depth_abs_rel",
  "depth_delta1", "depth_no_crossing", "num_rays", "num_samples", "step_m", "max_depth_m"}``,
  the model's depth along the input frames' sensor rays (:mod:`queryocc_pl.metrics.depth_error`).

Metric keys are absent when the metric was not computed: all of them when no sample could be
scored, the RayIoU keys when ``queryocc-eval`` was given no ray origins.

**NaN policy** (one for the whole project). A metric is NaN when it is undefined: ``0 / 0``, a
class that occurs in neither ground truth nor prediction, or a class the protocol does not score
(the mean over classes skips them: ``nanmean``). Such a value is ``null`` in the JSON report,
``-`` in printed tables, and not logged (the logger gets no value for that key in that epoch,
rather than a made-up 0.0). The numbers themselves are the metrics' float64 results, unrounded.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final

from torch import Tensor

from queryocc_pl.atomic_io import atomic_write_text
from queryocc_pl.classes import NUM_OCC3D_CLASSES, OCC3D_CLASS_NAMES, OCC3D_FREE_ID
from queryocc_pl.metrics.protocols import PROTOCOL_EVAL_IDS, RAYIOU_THRESHOLDS_M

#: Scalars of :class:`~queryocc_pl.metrics.OccupancyIoU`, in report order.
VOXEL_KEYS: Final[tuple[str, ...]] = ("mIoU", "mIoU_dynamic", "IoU_geo")
#: Per-threshold RayIoU keys, ``RayIoU@1`` ... (also the per-class keys).
RAY_THRESHOLD_KEYS: Final[tuple[str, ...]] = tuple(f"RayIoU@{t:g}" for t in RAYIOU_THRESHOLDS_M)
#: Scalars of :class:`~queryocc_pl.metrics.RayIoU`, in report order.
RAY_KEYS: Final[tuple[str, ...]] = ("RayIoU", *RAY_THRESHOLD_KEYS, "RayIoU_dynamic", "RayIoU_geo")
#: Every scalar metric key of a report, in order.
SCALAR_KEYS: Final[tuple[str, ...]] = (*VOXEL_KEYS, *RAY_KEYS)
#: The counts of a predict run (``num_samples``, ``bad_samples``, ``bad_tokens``) and the tokens
#: it wrote (``tokens``), beside its ``<token>.npz`` files
#: (:class:`queryocc_pl.callbacks.OccupancyPredictionWriter`).
PREDICT_REPORT_NAME: Final[str] = "predict_report.json"


def _defined(value: float | Tensor | None) -> float | None:
    """``value`` as a float, or None where it is undefined (NaN) -- the NaN policy."""
    if value is None:
        return None
    number = float(value)
    return None if math.isnan(number) else number


def build_metrics_report(
    voxel: Mapping[str, Tensor] | None,
    rays: Mapping[str, Tensor] | None,
    *,
    protocol: str,
    num_samples: int,
    bad_tokens: Sequence[str] = (),
    source: Mapping[str, Any],
) -> dict[str, Any]:
    """The metrics report (see the module docstring for its keys), JSON-ready.

    Args:
        voxel: ``OccupancyIoU.compute()`` (``mIoU``, ``mIoU_dynamic``, ``IoU_geo``, ``per_class``
            (18,)), or None when no sample was scored.
        rays: ``RayIoU.compute()`` (its scalars and ``per_class`` (3, 17)), or None when no
            sample was scored or no ray origins were given.
        protocol: the protocol both metrics were computed with.
        num_samples: samples scored.
        bad_tokens: samples left out as unreadable.
        source: what was scored (``command`` and its settings), stored as given.

    Returns:
        The report; undefined values (NaN) are None.
    """
    if protocol not in PROTOCOL_EVAL_IDS:
        raise ValueError(f"protocol: expected one of {tuple(PROTOCOL_EVAL_IDS)}, got {protocol!r}")
    bad_tokens = sorted(bad_tokens)
    report: dict[str, Any] = {
        "protocol": protocol,
        "num_samples": int(num_samples),
        "bad_samples": len(bad_tokens),
        "bad_tokens": bad_tokens,
    }
    if voxel is not None:
        report.update({key: _defined(voxel[key]) for key in VOXEL_KEYS})
    if rays is not None:
        report.update({key: _defined(rays[key]) for key in RAY_KEYS})
    if voxel is not None:
        report["per_class"] = _per_class(voxel, rays, PROTOCOL_EVAL_IDS[protocol])
    report["source"] = dict(source)
    return report


def _per_class(
    voxel: Mapping[str, Tensor], rays: Mapping[str, Tensor] | None, scored_ids: Sequence[int]
) -> dict[str, dict[str, float | None]]:
    """Class name -> IoU and RayIoU@tau; None where undefined or not scored by the protocol."""
    table: dict[str, dict[str, float | None]] = {}
    for c, name in enumerate(OCC3D_CLASS_NAMES):
        row: dict[str, float | None] = {"IoU": _defined(voxel["per_class"][c])}
        if rays is not None:
            ray_rows = rays["per_class"]  # (3, 17): thresholds x Occ3D ids 0..16
            for j, key in enumerate(RAY_THRESHOLD_KEYS):
                scored = c != OCC3D_FREE_ID and c in scored_ids
                row[key] = _defined(ray_rows[j][c]) if scored else None
        table[name] = row
    return table


def loggable_scalars(report: Mapping[str, Any]) -> dict[str, float]:
    """The report's defined scalar metrics, key -> value (undefined ones are not logged)."""
    return {key: report[key] for key in SCALAR_KEYS if report.get(key) is not None}


def write_metrics_report(report: Mapping[str, Any], path: str | os.PathLike[str]) -> Path:
    """Write ``report`` to ``path`` as strict JSON (no NaN), atomically; returns the path."""
    text = json.dumps(report, indent=2, allow_nan=False)
    return atomic_write_text(Path(path), text + "\n")


def format_report(report: Mapping[str, Any]) -> str:
    """The report as text: a per-class table of the protocol's classes (IoU and RayIoU@tau in
    percent, their means below), then the scalars; undefined values print as ``-``."""
    if "per_class" not in report:
        return "no sample was scored: no metrics"
    titles = ["IoU", *(key for key in RAY_THRESHOLD_KEYS if key in report)]
    columns = {
        title: [report["per_class"][name][title] for name in OCC3D_CLASS_NAMES] for title in titles
    }
    means = {"mean": [report["mIoU"], *(report[key] for key in titles[1:])]}
    table = format_class_table(columns, means, class_ids=PROTOCOL_EVAL_IDS[report["protocol"]])
    scalars = "\n".join(
        f"{key:<16}{_percent(report[key]):>8}" for key in SCALAR_KEYS if key in report
    )
    return f"{table}\n\n{scalars}"


def _percent(value: float | Tensor | None) -> str:
    number = _defined(value)
    return "-" if number is None else f"{100.0 * number:.2f}"


def format_class_table(
    columns: Mapping[str, Sequence[float | Tensor | None]],
    summary: Mapping[str, Sequence[float | Tensor | None]] | None = None,
    class_ids: Sequence[int] = tuple(range(NUM_OCC3D_CLASSES - 1)),
) -> str:
    """A fixed-width table: one row per class, one column per metric, values in percent.

    Args:
        columns: column title -> per-class values indexed by Occ3D id (fractions; NaN or None =
            undefined).
        summary: row title -> one value per column (e.g. the means), printed below a rule.
        class_ids: Occ3D ids to list, in order.

    Returns:
        The table as a string; undefined values print as ``-``.
    """
    titles = list(columns)
    name_width = max(len(OCC3D_CLASS_NAMES[c]) for c in class_ids)
    if summary:
        name_width = max(name_width, *(len(s) for s in summary))
    widths = [max(6, len(t)) for t in titles]
    header = " | ".join(
        [f"{'class':<{name_width}}"] + [f"{t:>{w}}" for t, w in zip(titles, widths, strict=True)]
    )
    lines = [header, "-" * len(header)]
    for c in class_ids:
        cells = [f"{_percent(columns[t][c]):>{w}}" for t, w in zip(titles, widths, strict=True)]
        lines.append(" | ".join([f"{OCC3D_CLASS_NAMES[c]:<{name_width}}", *cells]))
    if summary:
        lines.append("-" * len(header))
        for row, values in summary.items():
            cells = [f"{_percent(v):>{w}}" for v, w in zip(values, widths, strict=True)]
            lines.append(" | ".join([f"{row:<{name_width}}", *cells]))
    return "\n".join(lines)
