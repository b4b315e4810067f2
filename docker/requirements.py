"""Print the project's runtime dependencies from ``pyproject.toml``, minus torch/torchvision.

The Docker image takes torch and torchvision from its CUDA base image; pip installs everything
else from this list under a constraints file that pins the base image's torch, so nothing
replaces it. pyproject stays the only hand-maintained dependency list.

Usage: ``python docker/requirements.py [pyproject.toml] > requirements.txt``
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import tomllib

#: Provided by the base image, never installed by pip in the image.
FROM_BASE_IMAGE = ("torch", "torchvision")


def requirements(pyproject: Path) -> list[str]:
    """The ``[project] dependencies`` of ``pyproject`` without the base image's packages."""
    project = tomllib.loads(pyproject.read_text()).get("project", {})
    if "dependencies" not in project:
        raise SystemExit(f"{pyproject}: no [project] dependencies")
    out = []
    for spec in project["dependencies"]:
        name = re.split(r"[\s<>=!~;\[]", spec, maxsplit=1)[0].lower().replace("_", "-")
        if name not in FROM_BASE_IMAGE:
            out.append(spec)
    return out


if __name__ == "__main__":
    path = Path(sys.argv[1] if len(sys.argv) > 1 else "pyproject.toml")
    print("\n".join(requirements(path)))
