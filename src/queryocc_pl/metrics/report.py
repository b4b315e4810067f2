"""Plain-text per-class tables of Occ3D metrics, shared by ``queryocc-eval`` and the CLI."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from queryocc_pl.classes import OCC3D_CLASS_NAMES


def _percent(value: float) -> str:
    return "-" if value is None or math.isnan(value) else f"{100.0 * value:.2f}"


def format_class_table(
    columns: Mapping[str, Sequence[float]],
    summary: Mapping[str, Sequence[float]] | None = None,
    class_ids: Sequence[int] = tuple(range(17)),
) -> str:
    """A fixed-width table: one row per class, one column per metric, values in percent.

    Args:
        columns: column title -> per-class values indexed by Occ3D id (fractions, NaN = none).
        summary: row title -> one value per column (e.g. the means), printed below a rule.
        class_ids: Occ3D ids to list, in order.

    Returns:
        The table as a string; NaN prints as ``-``.
    """
    titles = list(columns)
    name_width = max(len(OCC3D_CLASS_NAMES[c]) for c in class_ids)
    if summary:
        name_width = max(name_width, *(len(s) for s in summary))
    widths = [max(6, len(t)) for t in titles]
    header = " | ".join(
        [f"{'class':<{name_width}}"] + [f"{t:>{w}}" for t, w in zip(titles, widths, strict=False)]
    )
    lines = [header, "-" * len(header)]
    for c in class_ids:
        cells = [
            f"{_percent(float(columns[t][c])):>{w}}" for t, w in zip(titles, widths, strict=False)
        ]
        lines.append(" | ".join([f"{OCC3D_CLASS_NAMES[c]:<{name_width}}", *cells]))
    if summary:
        lines.append("-" * len(header))
        for row, values in summary.items():
            cells = [f"{_percent(float(v)):>{w}}" for v, w in zip(values, widths, strict=False)]
            lines.append(" | ".join([f"{row:<{name_width}}", *cells]))
    return "\n".join(lines)
