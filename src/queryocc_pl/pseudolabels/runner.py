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

Sharded runs (``queryocc-prep ... --shard K/N``, N processes on one cache: torchrun, a SLURM array
or N plain commands): shard K takes the items ``K, K+N, K+2N, ...`` of the deterministic item
list, so the shards partition the work and each is resumable on its own. The manifest is then
read, changed and written under :meth:`PseudoLabelCache.locked` (``flock``): a shard adds itself to
the product's ``shards_done`` when it finishes, and the shard that completes the set writes the
entry exactly as one unsharded run would (``complete: true``, the entries on disk, no shard
fields) and removes the lock file, so the finished cache is byte-identical to an unsharded run's.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, TypeVar

from tqdm import tqdm

from queryocc_pl.formats.pseudolabel_cache import PRODUCTS, PseudoLabelCache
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


@dataclass(frozen=True)
class Shard:
    """Shard ``index`` of ``count`` (0-based): the items ``index, index + count, ...``."""

    index: int
    count: int

    def __post_init__(self) -> None:
        if self.count < 1 or not 0 <= self.index < self.count:
            raise PrepError(f"--shard {self.index}/{self.count}: expected K/N with 0 <= K < N")

    @classmethod
    def parse(cls, text: str) -> Shard:
        """``K/N`` (0-based K), or ``auto``: torchrun's ``RANK``/``WORLD_SIZE``, else a SLURM
        array's ``SLURM_ARRAY_TASK_ID`` (minus ``SLURM_ARRAY_TASK_MIN``) of
        ``SLURM_ARRAY_TASK_COUNT``."""
        if text == "auto":
            env = os.environ
            if "WORLD_SIZE" in env and "RANK" in env:
                return cls(int(env["RANK"]), int(env["WORLD_SIZE"]))
            if "SLURM_ARRAY_TASK_ID" in env and "SLURM_ARRAY_TASK_COUNT" in env:
                first = int(env.get("SLURM_ARRAY_TASK_MIN", "0"))
                task = int(env["SLURM_ARRAY_TASK_ID"]) - first
                return cls(task, int(env["SLURM_ARRAY_TASK_COUNT"]))
            raise PrepError(
                "--shard auto: neither RANK/WORLD_SIZE (torchrun) nor SLURM_ARRAY_TASK_ID/"
                "SLURM_ARRAY_TASK_COUNT (a SLURM array) is set; give --shard K/N"
            )
        try:
            index, count = (int(part) for part in text.split("/"))
        except ValueError:
            raise PrepError(f"--shard {text!r}: expected K/N (e.g. 0/4) or auto") from None
        return cls(index, count)

    def select(self, items: Sequence[T]) -> list[T]:
        return list(items[self.index :: self.count])

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


@dataclass
class RunStats:
    """Counts of one run (printed as JSON by the CLI)."""

    products: list[str]
    total: int = 0
    processed: int = 0
    skipped: int = 0
    entries: dict[str, int] = field(default_factory=dict)  # product -> entries now on disk
    shard: str | None = None
    images_per_s: float | None = None
    complete: bool = True  # every shard of a sharded run has finished

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "products": self.products,
            "total": self.total,
            "processed": self.processed,
            "skipped": self.skipped,
            "entries": dict(self.entries),
            "images_per_s": self.images_per_s,
        }
        if self.shard is not None:
            out["shard"] = self.shard
            out["complete"] = self.complete
        return out


def count_entries(cache: PseudoLabelCache, product: str) -> int:
    """Number of finished entries of ``product`` on disk (temp files excluded)."""
    return len(cache.keys(product))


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


def _record(
    cache: PseudoLabelCache,
    spec: ProductSpec,
    complete: bool,
    shard_fields: dict[str, Any] | None = None,
) -> int:
    count = count_entries(cache, spec.product)
    cache.record(
        spec.product,
        provider=spec.provider,
        parameters=spec.parameters,
        count=count,
        extra={
            "version": spec.version,
            "complete": complete,
            "runner_version": RUNNER_VERSION,
            **(shard_fields or {}),
        },
    )
    return count


def _shards_done(cache: PseudoLabelCache, spec: ProductSpec, shard: Shard) -> set[int]:
    """The shards of this ``count`` recorded as finished for ``spec.product`` (call locked)."""
    entry = cache.manifest().get("products", {}).get(spec.product) or {}
    if entry.get("shard_count") != shard.count:
        return set()
    return {int(k) for k in entry.get("shards_done", [])}


def _record_shard(cache: PseudoLabelCache, spec: ProductSpec, shard: Shard, finished: bool) -> bool:
    """Record this shard's start or finish; True when every shard has finished (then the entry
    is the unsharded run's). Call under ``cache.locked()``."""
    done = _shards_done(cache, spec, shard) | ({shard.index} if finished else set())
    if len(done) == shard.count:
        _record(cache, spec, complete=True)
        return True
    fields = {"shard_count": shard.count, "shards_done": sorted(done)}
    _record(cache, spec, complete=False, shard_fields=fields)
    return False


def run_resumable(
    cache: PseudoLabelCache,
    specs: Sequence[ProductSpec],
    items: Sequence[T],
    is_done: Callable[[T], bool],
    process: Callable[[T], None],
    overwrite: bool = False,
    desc: str = "prep",
    progress: bool = True,
    shard: Shard | None = None,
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
        progress: show a tqdm progress bar on stderr (items/s and the ETA of this shard).
        shard: process only this shard's items, as one of several concurrent processes (see
            the module docstring); ``None`` = all items.

    Returns:
        The run's counts; an exception inside ``process`` propagates after nothing else was
        touched (the finished entries stay, the manifest keeps ``complete: false``).
    """
    todo = shard.select(items) if shard is not None else list(items)
    with cache.locked() if shard is not None else contextlib.nullcontext():
        for spec in specs:
            check_compatible(cache, spec, overwrite)
        for spec in specs:
            if shard is None:
                _record(cache, spec, complete=False)
            else:
                _record_shard(cache, spec, shard, finished=False)
    stats = RunStats(products=[s.product for s in specs], total=len(todo))
    stats.shard = None if shard is None else str(shard)
    label = desc if shard is None else f"{desc} [shard {shard}]"
    bar: Iterable[T] = tqdm(todo, desc=label, unit="item", disable=not progress, dynamic_ncols=True)
    start = time.perf_counter()
    for item in bar:
        if not overwrite and is_done(item):
            stats.skipped += 1
            continue
        process(item)
        stats.processed += 1
    elapsed = time.perf_counter() - start
    stats.images_per_s = stats.processed / elapsed if stats.processed and elapsed > 0 else None
    if shard is None:
        for spec in specs:
            stats.entries[spec.product] = _record(cache, spec, complete=True)
        return stats
    with cache.locked():
        complete = [_record_shard(cache, spec, shard, finished=True) for spec in specs]
        for spec in specs:
            stats.entries[spec.product] = count_entries(cache, spec.product)
        stats.complete = all(complete)
        if stats.complete:
            cache.lock_path.unlink(missing_ok=True)  # nobody is left to write: as unsharded
    return stats
