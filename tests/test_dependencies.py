"""Every third-party package the distribution's packages (``src/queryocc_pl``, ``src/simtown``)
import is a declared dependency, and every declared runtime dependency is imported (directly,
or through the extra it exists for)."""

from __future__ import annotations

import ast
import re
import sys
from importlib.metadata import packages_distributions
from pathlib import Path

import tomllib

REPO = Path(__file__).resolve().parents[1]
#: the packages of the one distribution (queryocc_pl and its sibling, the simtown generator)
PACKAGES = ("queryocc_pl", "simtown")
#: declared for what they bring, not imported by name: wandb (Lightning's WandbLogger, the
#: configs' logger), torchvision (timm imports it; the pair must match torch)
NOT_IMPORTED_BY_NAME = {"wandb", "torchvision"}
#: the GroundedSAM provider's own packages, installed by its users from their repositories
#: (``queryocc-prep semantics --provider grounded_sam`` checks for them and says so)
OPTIONAL_PROVIDERS = {"groundingdino", "segment_anything"}


def _declared() -> set[str]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    names = set()
    for spec in project["dependencies"]:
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
    # an import may resolve to several distributions (cv2: both opencv builds); one suffices
    for module in _imported_top_level():
        names = {d.lower().replace("_", "-") for d in distributions[module]}
        assert names & declared, f"src imports {module!r} ({sorted(names)}): not in pyproject"
    unused = declared - imported - NOT_IMPORTED_BY_NAME
    assert not unused, f"declared in pyproject but never imported by src: {sorted(unused)}"
