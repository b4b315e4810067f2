"""Writing a simtown world to disk: the Python API behind ``queryocc-sim``.

``queryocc-sim``, the datamodules that generate their world when it is missing
(:mod:`simtown.datamodule`), the demo driver and the tests all call :func:`write_world`::

    from simtown.generate import write_world
    from simtown.config import SimConfig

    write_world(SimConfig(scenes=2, frames=4, val_scenes=1), Path("data/simtown-small"))

The nuScenes layout is written scene by scene (a rerun with the same parameters skips finished
scenes; the tables are written after the last one); ``fmt="av2"`` / ``"nuplan"`` write the same
scenes in the Argoverse 2 Sensor or nuPlan layout (:mod:`simtown.export_av2`,
:mod:`simtown.export_nuplan`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

from tqdm import tqdm

from queryocc_pl.atomic_io import folder_write_problem
from simtown.config import SimConfig
from simtown.fragments import finalize, load_fragment
from simtown.pipeline import generate_scene

FORMATS: Final[tuple[str, ...]] = ("nuscenes", "av2", "nuplan")


@dataclass
class WriteReport:
    """What :func:`write_world` did.

    Attributes:
        root: the dataset folder.
        fmt: the layout written.
        scenes: scenes in the dataset.
        rendered: scenes rendered by this call (the others were finished already; nuScenes only).
        keyframes: keyframes rendered by this call.
        wall_s: seconds this call took.
        per_keyframe_s: time per stage and keyframe (``timings=True``, nuScenes only).
    """

    root: Path
    fmt: str
    scenes: int
    rendered: int
    keyframes: int
    wall_s: float
    per_keyframe_s: dict[str, float] = field(default_factory=dict)


def write_world(
    config: SimConfig,
    root: Path,
    fmt: str = "nuscenes",
    *,
    workers: int = 1,
    sweeps_per_keyframe: int | None = None,
    pseudolabels: bool = False,
    timings: bool = False,
    progress: bool | None = None,
) -> WriteReport:
    """Write the simtown world of ``config`` into ``root`` in the layout ``fmt``.

    Args:
        config: the world (scenes, keyframes, seed, cameras, noise of the pseudo-labels).
        root: the dataset folder (created; a folder holding a world of other parameters is an
            error, never overwritten).
        fmt: ``nuscenes`` (with Occ3D GT and pseudo-labels), ``av2`` or ``nuplan``.
        workers: scenes rendered in parallel processes (nuScenes).
        sweeps_per_keyframe: AV2/nuPlan lidar sweeps per 0.5 s; None = the real 10 Hz / 20 Hz.
        pseudolabels: AV2/nuPlan: also write the rendered depth and semantics as a cache.
        timings: measure time per stage (nuScenes, single process).
        progress: show a progress bar (None = when writing to a terminal).

    Raises:
        ValueError: ``fmt`` unknown, ``root`` not writable, or a world of other parameters in it.
    """
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r}: expected one of {FORMATS}")
    problem = folder_write_problem(root)
    if problem is not None:
        raise ValueError(f"{root}: {problem}")
    root.mkdir(parents=True, exist_ok=True)
    disable = None if progress is None else not progress
    if fmt != "nuscenes":
        return _write_other(config, root, fmt, sweeps_per_keyframe, pseudolabels, disable)
    start = time.perf_counter()
    fragments = {}
    for i in range(config.scenes):
        frag = load_fragment(root, i, config)
        if frag is not None:
            fragments[i] = frag
    todo = [i for i in range(config.scenes) if i not in fragments]
    stage_s: dict[str, float] | None = {} if timings else None
    with tqdm(
        total=len(todo) * config.frames, unit="keyframe", desc="simtown", disable=disable
    ) as bar:
        if workers <= 1 or len(todo) <= 1 or timings:
            for i in todo:
                fragments[i] = generate_scene(config, root, i, progress=bar.update, timings=stage_s)
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                for i, frag in pool.map(_scene_job, [(config, root, i) for i in todo]):
                    fragments[i] = frag
                    bar.update(config.frames)
    finalize(root, config, [fragments[i] for i in range(config.scenes)])
    keyframes = len(todo) * config.frames
    per_keyframe = {k: v / max(1, keyframes) for k, v in sorted((stage_s or {}).items())}
    return WriteReport(
        root, fmt, config.scenes, len(todo), keyframes, time.perf_counter() - start, per_keyframe
    )


def _scene_job(job: tuple[SimConfig, Path, int]) -> tuple[int, dict]:
    config, root, index = job
    return index, generate_scene(config, root, index)


def _write_other(
    config: SimConfig,
    root: Path,
    fmt: str,
    sweeps_per_keyframe: int | None,
    pseudolabels: bool,
    disable: bool | None,
) -> WriteReport:
    """AV2 / nuPlan: the scenes rendered with that dataset's rig, in its layout."""
    from simtown import export_av2, export_nuplan

    module = export_av2 if fmt == "av2" else export_nuplan
    export: Callable[..., None] = (
        export_av2.export_av2 if fmt == "av2" else export_nuplan.export_nuplan
    )
    start = time.perf_counter()
    with tqdm(total=config.scenes, unit="scene", desc=f"simtown-{fmt}", disable=disable) as bar:
        export(
            config,
            root,
            sweeps_per_keyframe=sweeps_per_keyframe or module.DEFAULT_SWEEPS_PER_KEYFRAME,
            pseudolabels=pseudolabels,
            progress=bar.update,
        )
    keyframes = config.scenes * config.frames
    return WriteReport(
        root, fmt, config.scenes, config.scenes, keyframes, time.perf_counter() - start
    )
