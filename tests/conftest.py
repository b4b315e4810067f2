"""Test-wide settings: offline wandb / hub, one thread per test process (CI has 2 cores)."""

from __future__ import annotations

import fcntl
import logging
import os
import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch

torch.set_num_threads(1)


import pytest  # noqa: E402
import yaml  # noqa: E402

# the shipped-config runners (``tests/ops/shipped_runs.py``) for every test folder
sys.path.insert(0, str(Path(__file__).parent / "ops"))

#: the folder whose ``sitecustomize`` installs the shape checks in the suite's subprocesses
TYPECHECK_SITE = Path(__file__).parent / "typecheck"
#: the bytecode cache of the suite's processes (theirs alone: see below)
TYPECHECK_PYCACHE = Path(__file__).resolve().parents[1] / "build" / "pycache-typecheck"

# jaxtyping's import hook (pyproject's addopts) gives every module imported while a hooked
# ``queryocc_pl`` module runs, torch and Lightning included, a bytecode cache name of its own, and
# ``python -m`` under the hook (runpy) caches instrumented ``queryocc_pl`` bytecode under the
# ordinary name, which a process without the hook cannot run. So the suite's processes (and the
# subprocesses it starts, through PYTHONPYCACHEPREFIX) keep their bytecode in a tree of their own,
# written even where PYTHONDONTWRITEBYTECODE=1: without a cache each test process compiles ~4000
# modules from source (~40 s of CPU); cached, later starts cost nothing.
sys.pycache_prefix = str(TYPECHECK_PYCACHE)
sys.dont_write_bytecode = False


def pytest_configure(config: pytest.Config) -> None:
    """Subprocesses started by the suite (console scripts, torchrun workers) check shapes as the
    test processes do: they inherit pyproject's ``--jaxtyping-packages`` through the environment
    and ``tests/typecheck/sitecustomize.py`` installs the hook."""
    spec = config.getoption("jaxtyping_packages", default=None)
    if spec:
        os.environ["QUERYOCC_TEST_JAXTYPING"] = spec
        os.environ["PYTHONPYCACHEPREFIX"] = str(TYPECHECK_PYCACHE)
        paths = [str(TYPECHECK_SITE), *filter(None, [os.environ.get("PYTHONPATH")])]
        os.environ["PYTHONPATH"] = os.pathsep.join(paths)


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--require-browser",
        action="store_true",
        help="fail, instead of skipping, the browser tests when Debian's chromium is missing "
        "(make test-all and .ci/run pass it)",
    )


#: the session fixtures that one worker builds while the other waits for them (``shared_by_workers``)
SHARED_BUILDS: tuple[str, ...] = ("simtown_root", "demo_checkpoint")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Files in an order that keeps both xdist workers busy while the shared world and checkpoint
    are built (``--dist loadfile`` hands out whole files in this order): first the first file
    that needs the checkpoint (its worker builds the world, then the checkpoint), then every file
    that needs neither (the other worker runs them meanwhile; most tests first, so that a long
    parametrised file does not end the run on one worker), then the rest in their order.
    Without xdist the order changes nothing but the sequence."""
    files: dict[str, list[pytest.Item]] = {}
    for item in items:
        files.setdefault(item.nodeid.split("::")[0], []).append(item)

    def needs(name: str, file_items: list[pytest.Item]) -> bool:
        return any(name in getattr(item, "fixturenames", ()) for item in file_items)

    builder = next((f for f, its in files.items() if needs(SHARED_BUILDS[-1], its)), None)
    free = [f for f, its in files.items() if not any(needs(n, its) for n in SHARED_BUILDS)]
    free.sort(key=lambda f: -len(files[f]))  # the long parametrised files first, not last
    order = [*([builder] if builder else []), *free]
    order += [f for f in files if f not in set(order)]
    items[:] = [item for f in order for item in files[f]]


MIXED_CONFIG = Path(__file__).parents[1] / "configs" / "demo-mixed.yaml"
MIXED_CONFIG_ROOT = "data/simtown-mixed"


@pytest.fixture(autouse=True)
def _package_logger_restored() -> Iterator[None]:
    """Each test leaves the ``queryocc_pl`` logger as it found it: a console script's ``main``
    run in-process (``queryocc-cli``'s configures logging) gives it a handler on the test's
    captured stderr, which is closed after the test; a later test's log record would then end in
    "--- Logging error ---" and a traceback on stderr."""
    logger = logging.getLogger("queryocc_pl")
    handlers, level = list(logger.handlers), logger.level
    yield
    logger.handlers[:] = handlers
    logger.setLevel(level)


@pytest.fixture
def hand_checks() -> Iterator[None]:
    """Turns the suite's jaxtyping/beartype checks off for one test, so that it exercises the
    hand-written checks production relies on (the import hook runs only under pytest, see
    pyproject's ``addopts``); a test with this fixture asserts the hand check's ``ValueError``."""
    from shape_checks import shape_checks_off

    with shape_checks_off():
        yield


def shared_by_workers(
    tmp_path_factory: pytest.TempPathFactory, name: str, build: Callable[[Path], object]
) -> Path:
    """The folder ``name``, made by ``build`` once for the whole session: under pytest-xdist in
    the session's temp folder that every worker's own folder sits in (the first worker to ask
    builds it under an ``flock``, the others wait and read it), else in this process's."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent
    path, done = base / name, base / f"{name}.done"
    with (base / f"{name}.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.is_file():
            shutil.rmtree(path, ignore_errors=True)  # a worker that died while building
            path.mkdir()
            build(path)
            done.touch()
    return path


@pytest.fixture(scope="session")
def shared_build(
    tmp_path_factory: pytest.TempPathFactory,
) -> Callable[[str, Callable[[Path], object]], Path]:
    """``shared_build(name, build)``: :func:`shared_by_workers` for the session fixtures of the
    test folders' own conftest files."""
    return lambda name, build: shared_by_workers(tmp_path_factory, name, build)


@pytest.fixture(scope="session")
def simtown_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny simtown (2 scenes x 4 keyframes at 160x90, scene-0001 is val), made once per
    session and shared by the xdist workers; tests read it, never write it."""
    from simtown.config import SimConfig
    from simtown.generate import write_world

    config = SimConfig(scenes=2, frames=4, seed=3, val_scenes=1, image_width=160, image_height=90)
    return shared_by_workers(
        tmp_path_factory, "simtown", lambda root: write_world(config, root, progress=False)
    )


@pytest.fixture(scope="session")
def demo_checkpoint(simtown_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One step of ``configs/demo.yaml`` on the session simtown (``queryocc-cli fit`` in-process,
    CSV logger), made once per session and shared by the xdist workers; tests read it, never
    write it."""
    from shipped_runs import fit_one_step

    out = shared_by_workers(
        tmp_path_factory, "demo-checkpoint", lambda root: fit_one_step(simtown_root, root)
    )
    (checkpoint,) = out.rglob("last*.ckpt")
    return checkpoint


def _shrunk_mixed_data_block(root: Path) -> dict[str, Any]:
    """``configs/demo-mixed.yaml``'s ``data`` block, shrunk, with every path moved under ``root``:
    2 scenes x 2 keyframes at 160x90, one lidar sweep per keyframe (hence ``keyframe_hz`` 10 /
    20, see the exporters), small query counts."""
    data = yaml.safe_load(MIXED_CONFIG.read_text())["data"]
    args = data["init_args"]
    args.update(num_workers=0, batch_size=3)
    args["prepare_simtown"].update(
        root=str(root),
        scenes=2,
        frames=2,
        image_size=[160, 90],
        lidar_azimuth_steps=256,
        sweeps_per_keyframe=1,
    )
    for child in args["datasets"]:
        init = child["init_args"]
        for key in ("dataroot", "root"):
            if key in init:
                assert init[key].startswith(MIXED_CONFIG_ROOT), init[key]
                init[key] = init[key].replace(MIXED_CONFIG_ROOT, str(root), 1)
        if "AV2" in child["class_path"]:
            init["keyframe_hz"] = 10.0  # one sweep per keyframe period: every sweep is one
        if "NuPlan" in child["class_path"]:
            init["keyframe_hz"] = 20.0
        init["supervision"].update(n_queries=2048, points_per_frame=1500, offsets=[-1, 0, 1])
    return data


@pytest.fixture
def mixed_data_yaml(tmp_path: Path) -> Callable[[Path], Path]:
    """``make(root)``: writes the shrunk ``demo-mixed`` data block for data under ``root`` to a
    YAML file (pass it as ``--data FILE``) and returns the file."""

    def make(root: Path) -> Path:
        path = tmp_path / f"data-{root.name}.yaml"
        path.write_text(yaml.safe_dump(_shrunk_mixed_data_block(root)))
        return path

    return make
