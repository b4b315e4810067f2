"""The resumable loop of every ``queryocc-prep`` command: skip finished entries, write, record.

Why it is safe to kill at any moment: each entry is written atomically by the cache (temp file,
then ``os.replace``), so an entry either exists complete or not at all, and "done" is simply
"the file exists". A rerun therefore redoes nothing that was finished and loses nothing; and
because every provider is deterministic for a given input, an interrupted-then-resumed run leaves
byte-identical files to an uninterrupted one.

The manifest entry of each product is written twice: at the start with ``complete: false`` (so a
later run with *different* provider or parameters is refused instead of silently mixing two
kinds of labels in one cache) and at the end with ``complete: true`` and the number of entries
on disk. Both writes are atomic.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, TypeVar

from tqdm import tqdm

from queryocc_pl.pseudolabels.cache import PRODUCTS, PseudoLabelCache
from queryocc_pl.pseudolabels.images import PrepError

T = TypeVar("T")

#: Bumped when the meaning of the manifest fields written by the runner changes.
RUNNER_VERSION: Final[int] = 1


@dataclass(frozen=True)
class ProductSpec:
    """What one run writes into one product of the cache, recorded in the manifest.

    Attributes:
        product: ``depth``, ``semantics`` or ``vfm``.
        provider: e.g. ``lidar``, ``metric3d``, ``lidarseg``, ``dinov3``.
        version: the provider's own version string (bumped when its output changes).
        parameters: every option that changes the output (JSON-serialisable).
    """

    product: str
    provider: str
    version: str
    parameters: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.product not in PRODUCTS:
            raise ValueError(
                f"unknown product {self.product!r}; expected one of {sorted(PRODUCTS)}"
            )


@dataclass
class RunStats:
    """Counts of one run (printed as JSON by the CLI)."""

    products: list[str]
    total: int = 0
    processed: int = 0
    skipped: int = 0
    entries: dict[str, int] = field(default_factory=dict)  # product -> entries now on disk

    def as_dict(self) -> dict[str, Any]:
        return {
            "products": self.products,
            "total": self.total,
            "processed": self.processed,
            "skipped": self.skipped,
            "entries": dict(self.entries),
        }


def count_entries(cache: PseudoLabelCache, product: str) -> int:
    """Number of finished entries of ``product`` on disk (temp files excluded)."""
    folder = cache.root / product
    if not folder.is_dir():
        return 0
    suffix = PRODUCTS[product]
    return sum(1 for p in folder.rglob(f"*{suffix}") if not p.name.startswith("."))


def check_compatible(cache: PseudoLabelCache, spec: ProductSpec, overwrite: bool) -> None:
    """Refuse to add entries from a different provider or parameters to an existing product.

    Raises:
        PrepError: the manifest records ``spec.product`` with another provider, version or
            parameters and ``overwrite`` is false.
    """
    entry = cache.manifest().get("products", {}).get(spec.product)
    if entry is None or overwrite:
        return
    recorded = (entry.get("provider"), entry.get("version"), entry.get("parameters"))
    wanted = (spec.provider, spec.version, spec.parameters)
    if recorded != wanted:
        raise PrepError(
            f"{cache.manifest_path}: {spec.product!r} was made by provider {recorded[0]!r} "
            f"(version {recorded[1]!r}, parameters {recorded[2]!r}), not {wanted[0]!r} "
            f"(version {wanted[1]!r}, parameters {wanted[2]!r}); use another --out or --overwrite"
        )


def _record(cache: PseudoLabelCache, spec: ProductSpec, complete: bool) -> int:
    count = count_entries(cache, spec.product)
    cache.record(
        spec.product,
        provider=spec.provider,
        parameters=spec.parameters,
        count=count,
        extra={"version": spec.version, "complete": complete, "runner_version": RUNNER_VERSION},
    )
    return count


def run_resumable(
    cache: PseudoLabelCache,
    specs: Sequence[ProductSpec],
    items: Sequence[T],
    is_done: Callable[[T], bool],
    process: Callable[[T], None],
    overwrite: bool = False,
    desc: str = "prep",
    progress: bool = True,
) -> RunStats:
    """Run ``process`` on every item that is not done yet, then record the products.

    Args:
        cache: the destination cache.
        specs: the products this run writes (checked against, then recorded in, the manifest).
        items: the work items, in a deterministic order.
        is_done: whether an item's entries all exist already (skipped unless ``overwrite``).
        process: computes and writes one item's entries (through the cache's atomic writers).
        overwrite: recompute every item and replace the manifest entries.
        desc: progress-bar label.
        progress: show a tqdm progress bar on stderr.

    Returns:
        The run's counts; an exception inside ``process`` propagates after nothing else was
        touched (the finished entries stay, the manifest keeps ``complete: false``).
    """
    for spec in specs:
        check_compatible(cache, spec, overwrite)
    for spec in specs:
        _record(cache, spec, complete=False)
    stats = RunStats(products=[s.product for s in specs], total=len(items))
    bar: Iterable[T] = tqdm(items, desc=desc, unit="item", disable=not progress, dynamic_ncols=True)
    for item in bar:
        if not overwrite and is_done(item):
            stats.skipped += 1
            continue
        process(item)
        stats.processed += 1
    for spec in specs:
        stats.entries[spec.product] = _record(cache, spec, complete=True)
    return stats
