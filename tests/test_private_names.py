"""No module imports a ``_private`` name of another module, the project's or a library's: a
private name is free to change under its owner, so a caller that imports one breaks without
notice (a library upgrade, a refactoring of the defining module).

Every ``from m import _x`` and ``import m._x`` of every module under ``src/`` counts, those
inside functions included; ``__future__`` and dunder names are public.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _private_imports(path: Path, root: Path = SRC) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom):
            module = node.module or ""
            parts = [p for p in module.split(".") if _private(p)]
            names = [alias.name for alias in node.names if _private(alias.name)]
            if parts or names:
                found.append(
                    f"{path.relative_to(root)}:{node.lineno}: from {module} import "
                    + ", ".join(alias.name for alias in node.names)
                )
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if any(_private(p) for p in alias.name.split(".")):
                    found.append(f"{path.relative_to(root)}:{node.lineno}: import {alias.name}")
    return found


def test_no_module_imports_a_private_name() -> None:
    offenders = [line for path in sorted(SRC.rglob("*.py")) for line in _private_imports(path)]
    assert not offenders, "imports of private names:\n" + "\n".join(offenders)


def test_the_check_finds_a_private_import(tmp_path: Path) -> None:
    module = tmp_path / "m.py"
    module.write_text(
        "from a.b import public, _hidden\nimport c._d\nfrom e._f import g\n"
        "from __future__ import annotations\nfrom h import __version__\n"
    )
    found = _private_imports(module, root=tmp_path)
    assert [line.split(":")[1] for line in found] == ["1", "2", "3"]
