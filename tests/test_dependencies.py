"""Every third-party package the distribution's packages (``src/queryocc_pl``, ``src/simtown``)
import is a declared dependency, and every declared runtime dependency is imported (directly,
or through the extra it exists for)."""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from importlib.metadata import packages_distributions
from pathlib import Path

import tomllib
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

REPO = Path(__file__).resolve().parents[1]
#: the packages of the one distribution (queryocc_pl and its sibling, the simtown generator)
PACKAGES = ("queryocc_pl", "simtown")
#: declared for what they bring, not imported by name: wandb (Lightning's WandbLogger, the
#: configs' logger), torchvision (timm imports it; the pair must match torch)
NOT_IMPORTED_BY_NAME = {"wandb", "torchvision"}
#: the GroundedSAM providers' own packages, installed by their users from their repositories or
#: the ``grounded-sam2`` extra (``queryocc-prep semantics --provider grounded_sam|grounded_sam2``
#: checks for them and says so)
OPTIONAL_PROVIDERS = {"groundingdino", "segment_anything", "sam2"}
#: extras whose packages src imports (``queryocc-export``: onnx, onnxscript, onnxruntime;
#: ``queryocc-import rosbag`` and ``queryocc-sim --format rosbag2``: rosbags): they count as
#: declared, and each must be imported as the runtime dependencies are
IMPORTED_EXTRAS = ("deploy", "rosbag")


def _declared() -> set[str]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    names = set()
    extras = [spec for extra in IMPORTED_EXTRAS for spec in project["optional-dependencies"][extra]]
    for spec in [*project["dependencies"], *extras]:
        names.add(re.split(r"[\s<>=!~;\[]", spec, maxsplit=1)[0].lower().replace("_", "-"))
    return names


def _imported_top_level() -> set[str]:
    modules = set()
    for path in (p for name in PACKAGES for p in (REPO / "src" / name).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                modules.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                modules.add(node.module.split(".")[0])
    return modules - set(sys.stdlib_module_names) - {*PACKAGES, "__future__"} - OPTIONAL_PROVIDERS


def test_every_imported_package_is_declared_and_every_declared_one_is_used() -> None:
    distributions = packages_distributions()
    imported = set()
    for module in _imported_top_level():
        found = distributions.get(module)
        assert found, f"src imports {module!r}, which no installed distribution provides"
        imported.update(d.lower().replace("_", "-") for d in found)
    declared = _declared()
    # an import may resolve to several distributions (a module two of them install); one suffices
    for module in _imported_top_level():
        names = {d.lower().replace("_", "-") for d in distributions[module]}
        assert names & declared, f"src imports {module!r} ({sorted(names)}): not in pyproject"
    unused = declared - imported - NOT_IMPORTED_BY_NAME
    assert not unused, f"declared in pyproject but never imported by src: {sorted(unused)}"


#: the Docker image's lock (``make lock``) and what its base image provides instead
LOCK = REPO / "docker" / "requirements.lock"
FROM_BASE_IMAGE = {"torch", "torchvision"}
PIP_TIMEOUT_S = 180


def _pip(*args: str) -> subprocess.CompletedProcess[str]:
    """pip of the interpreter running the tests, i.e. of the environment under test."""
    return subprocess.run(
        [sys.executable, "-m", "pip", *args],
        capture_output=True,
        text=True,
        timeout=PIP_TIMEOUT_S,
        env={**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1"},
    )


def test_exactly_one_opencv_distribution_is_installed() -> None:
    # opencv-python and opencv-python-headless share cv2/: with both, the last installed wins
    listed = _pip("list", "--format=json")
    assert listed.returncode == 0, listed.stderr
    opencv = sorted(
        d["name"] for d in json.loads(listed.stdout) if d["name"].lower().startswith("opencv")
    )
    assert len(opencv) == 1, f"expected one OpenCV distribution, found {opencv}"


def test_pip_check_is_clean() -> None:
    checked = _pip("check")
    assert checked.returncode == 0, checked.stdout + checked.stderr


def _locked() -> dict[str, Version]:
    pins = {}
    for line in LOCK.read_text().splitlines():
        entry = line.split("#", 1)[0].strip()
        if entry:
            match = re.fullmatch(r"([A-Za-z0-9._-]+)==(\S+)", entry)
            assert match, f"{LOCK.name}: not an exact pin: {line!r}"
            pins[canonicalize_name(match[1])] = Version(match[2])
    return pins


def test_lock_pins_every_runtime_dependency_inside_pyproject_range() -> None:
    locked = _locked()
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    for spec in project["dependencies"]:
        requirement = Requirement(spec)
        name = canonicalize_name(requirement.name)
        if name in FROM_BASE_IMAGE:
            assert name not in locked, f"{name} comes from the base image, not {LOCK.name}"
            continue
        assert name in locked, f"{spec!r} is not in {LOCK.name}: run `make lock`"
        assert requirement.specifier.contains(locked[name], prereleases=True), (
            f"{LOCK.name} pins {name}=={locked[name]}, outside pyproject's {spec!r}: run `make lock`"
        )
    # nor what only the base image's torch needs: pip must never swap its CUDA stack
    base_stack = sorted(n for n in locked if n.startswith("nvidia-") or n == "triton")
    assert not base_stack, f"{LOCK.name} pins the base image's CUDA stack: {base_stack}"
    assert [n for n in locked if n.startswith("opencv")] == ["opencv-python-headless"]
