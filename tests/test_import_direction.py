"""Imports run one way (docs/architecture.md, "Packages and layers"): cli -> model -> evaluation
-> data -> supervision, metrics -> geometry; nothing imports back up that chain, and
``queryocc_pl`` never imports the generator.

Every ``import`` / ``from ... import`` of every module counts, those inside functions included.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "queryocc_pl"

#: the modules at the bottom: anything may import them, they import only each other
BASE = {
    "calibration",
    "classes",
    "atomic_io",
    "console",
    "errors",
    "formats",
    "geometry",
}
#: stage -> the stages it may import (besides itself and BASE)
ALLOWED: dict[str, set[str]] = {
    "geometry": set(),
    "supervision": set(),
    "metrics": set(),
    "data": {"supervision"},
    "pseudolabels": {"data", "supervision"},
    # one stage's metrics, tally and report; below the module that calls it
    "evaluation": {"data", "supervision", "metrics"},
    "model": {"data", "supervision", "metrics", "evaluation"},
    "viz": {"data", "supervision", "metrics"},
    "callbacks": {"model", "evaluation", "data", "supervision", "metrics", "viz"},
    # the ONNX export, its parity check and the torch-free runtime (deploy/runtime.py imports
    # no stage at all: test_deploy_runtime_imports_no_stage)
    "deploy": {"model", "data", "supervision", "metrics"},
    "bench": {
        "model",
        "data",
        "supervision",
        "metrics",
        "pseudolabels",
        "deploy",
    },
    "cli": {
        "model",
        "evaluation",
        "data",
        "supervision",
        "metrics",
        "pseudolabels",
        "viz",
        "callbacks",
        "bench",
        "deploy",
    },
}


def _stage(module: str) -> str:
    """``queryocc_pl.data.batch`` -> ``data``."""
    parts = module.split(".")[1:]
    return parts[0] if parts else ""


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{alias.name}" for alias in node.names]
            # `from queryocc_pl import pseudolabels` names the submodule
            found += [(node.lineno, name) for name in names]
    return found


def _violations() -> list[str]:
    problems = []
    for path in sorted(PACKAGE.rglob("*.py")):
        source = _module_name(path)
        stage = _stage(source)
        allowed = BASE | {stage} if stage in BASE else BASE | {stage} | ALLOWED.get(stage, set())
        for line, target in _imports(path):
            top = target.split(".")[0]
            where = f"{path.relative_to(SRC)}:{line}"
            if top == "simtown":
                problems.append(f"{where} imports the generator ({target})")
                continue
            if top != "queryocc_pl" or target.count(".") < 1:
                continue
            target_stage = _stage(target)
            first = target.split(".")[1]
            if not ((PACKAGE / first).is_dir() or (PACKAGE / f"{first}.py").is_file()):
                continue  # a name of the package root (queryocc_pl.__version__)
            if stage in BASE and target_stage not in BASE:
                problems.append(f"{where}: base module {stage} imports {target}")
            elif stage not in ALLOWED and stage not in BASE:
                problems.append(f"{where}: stage {stage!r} is not in the layout table")
            elif target_stage not in allowed:
                problems.append(f"{where}: {stage} imports {target} (stage {target_stage})")
    return problems


def test_imports_run_one_way_and_never_reach_the_generator() -> None:
    problems = _violations()
    assert not problems, "\n".join(problems)


def test_every_stage_folder_is_in_the_layout_table() -> None:
    folders = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    assert folders <= set(ALLOWED) | BASE, folders - set(ALLOWED) - BASE


#: what the torch-free runtime may import of the package: modules that import no torch
RUNTIME_IMPORTS = {
    "queryocc_pl.atomic_io",
    "queryocc_pl.calibration",
    "queryocc_pl.errors",
    "queryocc_pl.deploy.sidecar",
}


def test_deploy_runtime_imports_no_stage() -> None:
    # deploy/runtime.py runs without torch (tests/deploy/test_runtime.py runs it with torch
    # blocked); its package imports are the torch-free leaves alone, and so are theirs
    for relative in ("deploy/runtime.py", "deploy/sidecar.py", "deploy/__init__.py"):
        found = {t for _, t in _imports(PACKAGE / relative) if t.startswith("queryocc_pl")}
        found = {t.rsplit(".", 1)[0] if t not in RUNTIME_IMPORTS else t for t in found}
        assert found <= RUNTIME_IMPORTS, (relative, found - RUNTIME_IMPORTS)


@pytest.mark.parametrize(
    ("module", "stage"),
    [
        ("queryocc_pl.data.batch", "data"),
        ("queryocc_pl.formats.pseudolabel_cache.entries", "formats"),
        ("queryocc_pl.pseudolabels.metric3d", "pseudolabels"),
        ("queryocc_pl.classes", "classes"),
    ],
)
def test_stage_of_a_module(module: str, stage: str) -> None:
    assert _stage(module) == stage
