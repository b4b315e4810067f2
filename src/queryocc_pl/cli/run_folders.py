"""Where a config's runs live, and which one ``--ckpt_path last`` continues.

Lightning puts a run's checkpoints under its first logger's folder,
``<save_dir>/<name>/<version>/checkpoints`` (for a ``WandbLogger`` ``name`` is the project and
``version`` the run id; for TensorBoard/CSV loggers ``version_<n>``), or under
``<default_root_dir>/checkpoints`` without a logger. A new process gets a new wandb id (or the
next ``version_<n>``), so Lightning's own ``ckpt_path="last"`` looks into a new, empty folder.
:func:`find_last_checkpoint` looks at every run of the config's output folder instead (and at the
``dirpath`` of every configured ``ModelCheckpoint``) and returns the newest ``last*.ckpt`` with the
logger version that wrote it, so the resumed run continues in the same folder and, under wandb,
the same run id. :func:`best_checkpoint` finds which checkpoint a run's ``ModelCheckpoint`` kept
as best (from its newest ``last.ckpt`` and the checkpoints beside it), so ``test --ckpt_path best``
works in a new process too.
"""

from __future__ import annotations

import contextlib
import math
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

#: Lightning's default logger name (``TensorBoardLogger``/``CSVLogger`` ``name``).
DEFAULT_LOGGER_NAME = "lightning_logs"


@dataclass(frozen=True)
class RunFolders:
    """Layout of one config's runs.

    Attributes:
        root: the folder whose sub-folders are runs (``<save_dir>/<name>``), or the folder that
            holds ``checkpoints/`` directly when ``version_key`` is None.
        version_key: the logger ``init_args`` key that names a run (``"id"`` for wandb,
            ``"version"`` for TensorBoard/CSV), None without a logger.
        extra_dirs: ``dirpath`` of configured ``ModelCheckpoint`` callbacks.
    """

    root: Path
    version_key: str | None
    extra_dirs: tuple[Path, ...] = ()


@dataclass(frozen=True)
class LastCheckpoint:
    """The checkpoint ``last`` resolves to, and the run (logger version) it belongs to."""

    path: Path
    version: str | None


def _get(node: Any, key: str, default: Any = None) -> Any:
    if node is None:
        return default
    if isinstance(node, dict):
        return node.get(key, default)
    return getattr(node, key, default)


def _first_logger(trainer: Any) -> Any:
    logger = _get(trainer, "logger", None)
    if isinstance(logger, list | tuple):
        return logger[0] if logger else False
    return logger


def run_folders(trainer: Any) -> RunFolders:
    """The run layout of a parsed ``trainer`` config (Namespace or dict)."""
    default_root = Path(_get(trainer, "default_root_dir") or ".")
    extra = []
    for callback in _get(trainer, "callbacks", None) or []:
        class_path = str(_get(callback, "class_path", ""))
        dirpath = _get(_get(callback, "init_args"), "dirpath")
        if class_path.endswith("Checkpoint") and dirpath:
            extra.append(Path(dirpath))
    logger = _first_logger(trainer)
    if logger is False:
        return RunFolders(default_root, None, tuple(extra))
    if logger is None or logger is True:  # Lightning's default TensorBoard/CSV logger
        return RunFolders(default_root / DEFAULT_LOGGER_NAME, "version", tuple(extra))
    class_path = str(_get(logger, "class_path", type(logger).__name__))
    init = _get(logger, "init_args", None)
    if class_path.endswith("WandbLogger"):
        save_dir = _get(init, "save_dir") or _get(init, "dir") or default_root
        name = _get(init, "project") or DEFAULT_LOGGER_NAME
        return RunFolders(Path(save_dir) / str(name), "id", tuple(extra))
    save_dir = _get(init, "save_dir") or default_root
    name = _get(init, "name", DEFAULT_LOGGER_NAME)
    root = Path(save_dir) / str(name) if name else Path(save_dir)
    return RunFolders(root, "version", tuple(extra))


def find_last_checkpoint(folders: RunFolders) -> LastCheckpoint | None:
    """The newest ``last*.ckpt`` of any run of ``folders`` (None when there is none)."""
    candidates: list[tuple[float, Path, str | None]] = []

    def add(path: Path, version: str | None) -> None:
        with contextlib.suppress(OSError):  # removed while we looked
            candidates.append((path.stat().st_mtime, path, version))

    if folders.version_key is None:
        for path in (folders.root / "checkpoints").glob("last*.ckpt"):
            add(path, None)
    elif folders.root.is_dir():
        for path in folders.root.glob("*/checkpoints/last*.ckpt"):
            add(path, path.parent.parent.name)
    for folder in folders.extra_dirs:
        for path in folder.glob("last*.ckpt"):
            add(path, version_of_checkpoint(path, folders))
    if not candidates:
        return None
    _, path, version = max(candidates, key=lambda c: (c[0], str(c[1])))
    return LastCheckpoint(path, version)


def version_of_checkpoint(path: Path, folders: RunFolders) -> str | None:
    """The run (logger version) a checkpoint file belongs to, if it lies in ``folders``."""
    if folders.version_key is None:
        return None
    try:
        relative = path.resolve().relative_to(folders.root.resolve())
    except ValueError:
        return None
    parts = relative.parts
    if len(parts) == 3 and parts[1] == "checkpoints":
        return parts[0]
    return None


def _monitor_states(path: Path) -> dict[str, dict[str, Any]]:
    """The monitoring ``ModelCheckpoint`` states saved in checkpoint ``path``, by state key."""
    checkpoint = torch.load(path, map_location="cpu", mmap=True, weights_only=True)
    return {
        key: state
        for key, state in (checkpoint.get("callbacks") or {}).items()
        if isinstance(state, dict) and state.get("monitor")
    }


def best_checkpoint(last: Path) -> Path | None:
    """The best checkpoint of the run whose newest ``last.ckpt`` is ``last``.

    A monitoring ``ModelCheckpoint``'s state names ``best_model_path`` and its score; a path that
    no longer exists (a moved run folder) is looked up by name beside ``last``. ``last`` is
    written at a step's end, before that step's validation, so its record can be one validation
    old: the best it names may since have been replaced (and deleted, with ``save_top_k: 1``) by
    a better one, which recorded itself when it was written. So every checkpoint beside ``last``
    (and beside the recorded best) that records itself as best of the same callback is a
    candidate too, and the best score wins (ties: the later one). None when no monitored best
    was saved (no validation ran).
    """
    states = _monitor_states(last)
    candidates: list[tuple[float, int, Path]] = []
    modes: dict[str, str] = {}
    folders = {last.parent}
    for key, state in states.items():
        recorded = state.get("best_model_path")
        if not recorded:
            continue
        modes[key] = _mode_of(key)
        folders.add(Path(recorded).parent)
        for candidate in (Path(recorded), last.parent / Path(recorded).name):
            if candidate.is_file():
                candidates.append((_score(state, modes[key]), -1, candidate))
                break
    if not modes:
        return None
    for folder in sorted(folders):
        for path in sorted(folder.glob("*.ckpt")) if folder.is_dir() else []:
            if path == last:
                continue
            try:
                others = _monitor_states(path)
            except (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError):
                continue  # an unreadable file is no candidate
            for key, mode in modes.items():
                state = others.get(key)
                if state and Path(str(state.get("best_model_path", ""))).name == path.name:
                    candidates.append((_score(state, mode), path.stat().st_mtime_ns, path))
    if not candidates:
        return None
    return max(candidates, key=lambda c: (c[0], c[1]))[2]


def _mode_of(state_key: str) -> str:
    """``max`` or ``min``: Lightning keeps a ``ModelCheckpoint``'s mode in its state key only
    (``ModelCheckpoint{'monitor': ..., 'mode': 'max', ...}``); ``min`` is its default."""
    return "max" if "'mode': 'max'" in state_key else "min"


def _score(state: dict[str, Any], mode: str) -> float:
    """A recorded ``best_model_score`` as a value to maximise (``mode: min`` negated)."""
    raw = state.get("best_model_score")
    score = float(raw) if raw is not None else float("nan")
    if math.isnan(score):  # never the best
        return float("-inf")
    return score if mode == "max" else -score
