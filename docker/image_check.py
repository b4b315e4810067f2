"""The checks docker/Dockerfile runs while it builds the image; each exits non-zero with a reason.

``python docker/image_check.py base``: before installing anything, the base image is what
docker/requirements.lock was resolved for (Python 3.11, the torch/torchvision of
docker/base-image.txt; a CUDA build of any local variant, e.g. ``2.9.1+cu128``).
``python docker/image_check.py installed``: after installing the lock, torch is still the base
image's CUDA build, exactly one OpenCV distribution is installed, and cv2, av2 and the nuScenes
devkit import.

Either check takes ``--torch VERSION`` and/or ``--torchvision VERSION``: the torch/torchvision the
environment is meant to hold, in place of docker/base-image.txt's pins (still a CUDA build, and
every other check unchanged). docker/lock_check.py installs the lock beside this machine's torch
and passes them; the Dockerfile passes none, so the image is held to docker/base-image.txt.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from importlib.metadata import distributions, version
from pathlib import Path

BASE_IMAGE_PINS = Path(__file__).resolve().parent / "base-image.txt"
PYTHON = (3, 11)
#: the options that replace a pin of docker/base-image.txt, by distribution
PIN_OPTIONS = {"--torch": "torch", "--torchvision": "torchvision"}


def _pins() -> dict[str, str]:
    pins = {}
    for line in BASE_IMAGE_PINS.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, pinned = line.partition("==")
            pins[name.strip()] = pinned.strip()
    return pins


def check_base(expected: dict[str, str] | None = None) -> list[str]:
    """``expected``: versions that replace docker/base-image.txt's pins (``--torch`` ...)."""
    expected = expected or {}
    errors = []
    if sys.version_info[:2] != PYTHON:
        errors.append(
            f"Python {sys.version_info[0]}.{sys.version_info[1]}, but the lock is for "
            f"{PYTHON[0]}.{PYTHON[1]}: `make lock` for this base image (docker/lock.py)"
        )
    for name, pinned in {**_pins(), **expected}.items():
        found = version(name).split("+")[0]
        if found != pinned and name in expected:
            errors.append(f"the environment has {name} {found}, --{name} {pinned} was asked for")
        elif found != pinned:
            errors.append(
                f"the base image has {name} {found}, docker/base-image.txt pins {pinned}: "
                "edit docker/base-image.txt, then `make lock`"
            )
    import torch

    if torch.version.cuda is None:
        errors.append(f"torch {torch.__version__} in the base image is not a CUDA build")
    return errors


def check_installed(expected: dict[str, str] | None = None) -> list[str]:
    errors = check_base(expected)
    opencv = sorted(
        d.metadata["Name"]
        for d in distributions()
        if d.metadata["Name"].lower().startswith("opencv")
    )
    if len(opencv) != 1:
        errors.append(f"expected one OpenCV distribution (they share cv2/), found {opencv}")
    for module in ("cv2", "av2.utils.io", "nuscenes.nuscenes"):
        try:
            importlib.import_module(module)
        except Exception as error:  # report every failure, not only the first
            errors.append(f"import {module}: {type(error).__name__}: {error}")
    return errors


def main(argv: list[str]) -> int:
    checks = {"base": check_base, "installed": check_installed}
    parser = argparse.ArgumentParser(
        prog="python docker/image_check.py", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("check", choices=checks)
    for option, name in PIN_OPTIONS.items():
        parser.add_argument(
            option,
            metavar="VERSION",
            help=f"the {name} the environment is meant to hold (default: docker/base-image.txt's)",
        )
    args = parser.parse_args(argv)  # exits 2 on a bad command line
    check = args.check
    expected = {name: getattr(args, name) for name in PIN_OPTIONS.values() if getattr(args, name)}
    errors = checks[check](expected)
    for error in errors:
        print(f"image check failed: {error}", file=sys.stderr)
    if not errors:
        import torch

        print(f"image check ({check}): torch {torch.__version__}, CUDA {torch.version.cuda}")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
