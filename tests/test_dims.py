"""Every jaxtyping shape string in ``src/queryocc_pl`` names only dimensions of ``dims.py``."""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import jaxtyping
import pytest
import torch

from queryocc_pl.dims import DIMENSIONS
from queryocc_pl.geometry.se3 import se3_apply

PACKAGE = Path(__file__).parents[1] / "src" / "queryocc_pl"

#: jaxtyping's dtype-kind subscripts (``Float[Tensor, "b c"]``).
ARRAY_KINDS = frozenset(
    {
        "Shaped",
        "Num",
        "Real",
        "Inexact",
        "Float",
        "Float16",
        "Float32",
        "Float64",
        "BFloat16",
        "Integer",
        "Int",
        "Int8",
        "Int16",
        "Int32",
        "Int64",
        "UInt",
        "UInt8",
        "UInt16",
        "UInt32",
        "UInt64",
        "Bool",
        "Complex",
        "Key",
    }
)


def _kind_name(node: ast.expr) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):  # jaxtyping.Float[...]
        return node.attr
    return None


def shape_strings(source: str) -> list[tuple[int, str]]:
    """``(line, shape string)`` of every ``Kind[array, "shape"]`` subscript in ``source``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Subscript) or _kind_name(node.value) not in ARRAY_KINDS:
            continue
        index = node.slice
        if (
            isinstance(index, ast.Tuple)
            and len(index.elts) == 2
            and isinstance(index.elts[1], ast.Constant)
            and isinstance(index.elts[1].value, str)
        ):
            found.append((node.lineno, index.elts[1].value))
    return found


def dimension_names(shape: str) -> list[str]:
    """The named dimensions of a shape string: numbers, ``...`` and ``_`` left out, the
    variadic ``*``, broadcast ``#`` and unchecked ``_`` prefixes stripped."""
    names = []
    for token in shape.split():
        name = token.lstrip("*#_?").rstrip("?")
        if name in ("", "...", "_") or name.isdigit():
            continue
        names.append(name.split("=")[0])  # "name=expr" binds a name
    return names


def test_shape_parser_on_hand_made_source() -> None:
    source = (
        'def f(x: Float[Tensor, "*#batch n_cams 3"], y: jaxtyping.Int[Tensor, " q"]) -> None: ...'
    )
    assert shape_strings(source) == [(1, "*#batch n_cams 3"), (1, " q")]
    assert dimension_names("*#batch n_cams 3 ... _ _k") == ["batch", "n_cams", "k"]


def test_every_named_dimension_is_in_the_vocabulary() -> None:
    files = sorted(PACKAGE.rglob("*.py"))
    unknown = []
    n_shapes = 0
    for path in files:
        for line, shape in shape_strings(path.read_text()):
            n_shapes += 1
            unknown.extend(
                f"{path.relative_to(PACKAGE)}:{line}: {name!r} in {shape!r}"
                for name in dimension_names(shape)
                if name not in DIMENSIONS
            )
    assert n_shapes > 200, n_shapes  # the parser found the annotations at all
    assert not unknown, "dimensions missing from queryocc_pl/dims.py:\n" + "\n".join(unknown)


def test_the_docstring_table_lists_exactly_the_vocabulary() -> None:
    import queryocc_pl.dims as dims

    table = re.findall(r"^``([^`]+)``\s", dims.__doc__ or "", flags=re.M)
    documented = {name.lstrip("*") for row in table for name in row.split()}
    assert documented == DIMENSIONS


def test_the_suite_checks_shapes() -> None:
    """pyproject's ``--jaxtyping-packages`` hooked ``queryocc_pl``: a clashing dimension raises.
    A run without the hook (addopts overridden, the plugin missing, ``JAXTYPING_DISABLE=1``) fails
    here: the suite's shape checks are part of what it tests."""
    assert not jaxtyping.config.jaxtyping_disable, "JAXTYPING_DISABLE is set: no shape checks"
    assert hasattr(se3_apply, "__wrapped__"), (
        "queryocc_pl is not under jaxtyping's import hook (pyproject's --jaxtyping-packages)"
    )
    assert se3_apply(torch.eye(4), torch.ones(5, 3)).shape == (5, 3)
    with pytest.raises(jaxtyping.TypeCheckError, match="points_src"):
        se3_apply(torch.eye(4), torch.ones(5, 2))


def test_the_suites_subprocesses_check_shapes() -> None:
    """A console script or torchrun worker started by the suite inherits the hook
    (``tests/typecheck/sitecustomize.py``): the same clash raises there."""
    code = (
        "import torch\n"
        "from jaxtyping import TypeCheckError\n"
        "from queryocc_pl.geometry.se3 import se3_apply\n"
        "try:\n"
        "    se3_apply(torch.eye(4), torch.ones(5, 2))\n"
        "except TypeCheckError as error:\n"
        "    print('checked', 'points_src' in str(error))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=os.environ
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == "checked True", result.stdout + result.stderr[-2000:]
