"""CI check of docker/requirements.lock without a Docker engine: what docker/Dockerfile does with
the lock, in a fresh virtual environment, with this machine's torch in place of the base image's.

1. A fresh venv, ``build/lock-venv`` (``--venv``), removed and recreated on every run.
2. The base image's stand-in: torch and torchvision, with every distribution they need, exactly
   as installed in the project's ``.venv`` (this machine's torch: the versions are read from its
   metadata, never written here), hard-linked into the venv's site-packages from their RECORD
   files: a few seconds, where installing the 5.5 GB CUDA build again takes minutes of disk time.
   pip never writes into an existing file (it unlinks first), so ``.venv`` is never touched.
3. ``pip install --no-deps --find-links build/wheels -r docker/requirements.lock`` (``--lock``),
   av2's headless wheel from build/wheels (docker/av2_headless.py makes it when missing).
4. ``pip check``, then ``docker/image_check.py installed --torch V --torchvision V``.
5. ``pip install --no-deps -e .``, ``pip check``, ``queryocc-cli --help``.

Usage: ``.venv/bin/python docker/lock_check.py [--lock FILE] [--venv DIR]`` (any other Python
re-runs it with .venv's, whose torch and ``packaging`` it reads). Prints each command; exits
non-zero, naming the step, on the first failure.
"""

from __future__ import annotations

import argparse
import errno
import importlib.metadata
import os
import shutil
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEV_VENV = ROOT / ".venv"
WHEELS = ROOT / "build" / "wheels"
#: the distributions the base image provides (docker/base-image.txt pins them for the image)
BASE = ("torch", "torchvision")


class StepError(Exception):
    """A step of the check failed; the message names it."""


def run(step: str, command: list[str | Path], **kwargs) -> None:
    """Run ``command`` (printed, timed); a non-zero exit fails ``step``."""
    began = time.monotonic()
    print("+ " + " ".join(str(part) for part in command), flush=True)
    try:
        subprocess.run([str(part) for part in command], check=True, cwd=ROOT, **kwargs)
    except subprocess.CalledProcessError as error:
        raise StepError(f"{step}: exit status {error.returncode}") from None
    except OSError as error:
        raise StepError(f"{step}: {error}") from None
    print(f"  ({time.monotonic() - began:.0f} s)", flush=True)


def closure(site: Path, roots: tuple[str, ...]) -> list[importlib.metadata.Distribution]:
    """The distributions installed in ``site`` that ``roots`` need, themselves included (markers
    evaluated for this interpreter, requested extras followed)."""
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    installed = {
        canonicalize_name(dist.metadata["Name"]): dist
        for dist in importlib.metadata.distributions(path=[str(site)])
    }
    extras: dict[str, set[str]] = {}
    queue = [(canonicalize_name(root), frozenset(), "the base image") for root in roots]
    while queue:
        name, wanted, needed_by = queue.pop()
        if name in extras and wanted <= extras[name]:
            continue
        if name not in installed:
            raise StepError(f"{name}, needed by {needed_by}, is not installed in {site}")
        extras[name] = extras.get(name, set()) | wanted
        for text in installed[name].requires or []:
            requirement = Requirement(text)
            marker = requirement.marker
            if marker is None or any(marker.evaluate({"extra": e}) for e in {"", *extras[name]}):
                queue.append(
                    (canonicalize_name(requirement.name), frozenset(requirement.extras), name)
                )
    return [installed[name] for name in sorted(extras)]


def link_distributions(dists: list[importlib.metadata.Distribution], site: Path) -> int:
    """Hard-link (copy across file systems) every file of ``dists`` under their site-packages
    into ``site``; files outside it (console scripts in bin/) are left out. Returns the count."""
    count = 0
    for dist in dists:
        source_site = os.path.abspath(dist.locate_file(""))
        if dist.files is None:
            raise StepError(f"{dist.metadata['Name']} has no RECORD in {source_site}")
        for file in dist.files:
            source = Path(dist.locate_file(file))
            relative = Path(os.path.relpath(os.path.abspath(source), source_site))
            if relative.parts[0] == ".." or not source.is_file():
                continue
            target = site / relative
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(source, target)
            except FileExistsError:
                # listed twice (numpy's RECORD), or a file two distributions share
                if not os.path.samefile(source, target):
                    raise StepError(f"{target} is two different files") from None
                continue
            except OSError as error:
                if error.errno != errno.EXDEV:
                    raise
                shutil.copy2(source, target)  # a new file: never writes into .venv's
            count += 1
    return count


def remove_venv(venv: Path) -> None:
    """``rm -rf venv``, for a virtual environment other than .venv only."""
    if venv == DEV_VENV.resolve() or venv in ROOT.parents or venv == ROOT:
        raise StepError(f"--venv {venv}: not the project's .venv or a folder above it")
    if venv.exists() and not (venv / "pyvenv.cfg").is_file():
        raise StepError(f"--venv {venv} exists and is no virtual environment: not removing it")
    print(f"+ rm -rf {venv}", flush=True)
    began = time.monotonic()
    shutil.rmtree(venv, ignore_errors=True)
    if venv.exists():
        raise StepError(f"could not remove {venv}")
    print(f"  ({time.monotonic() - began:.0f} s)", flush=True)


def check(lock: Path, venv: Path) -> None:
    try:
        versions = {name: importlib.metadata.version(name) for name in BASE}
    except importlib.metadata.PackageNotFoundError as error:
        raise StepError(f"{error.name} is not installed in {DEV_VENV} (`make install`)") from None
    print(
        f"lock check: {lock} in a fresh {venv}, beside "
        + ", ".join(f"{name} {found}" for name, found in versions.items())
        + f" from {DEV_VENV.name}",
        flush=True,
    )
    if not lock.is_file():
        raise StepError(f"no lock file {lock}")
    python = venv / "bin" / "python"
    pip = [python, "-m", "pip"]

    run(
        f"building av2's headless wheel into {WHEELS} (docker/av2_headless.py)",
        [sys.executable, "docker/av2_headless.py", WHEELS],
        stdout=subprocess.DEVNULL,
    )

    remove_venv(venv)
    base_python = getattr(sys, "_base_executable", sys.executable)
    run("creating the venv", [base_python, "-m", "venv", venv])
    # .venv's pip, the one the project is tested with (`make install` upgrades it)
    run("installing pip", [*pip, "install", "--quiet", f"pip=={importlib.metadata.version('pip')}"])

    began = time.monotonic()
    site = Path(
        subprocess.run(
            [python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
    )
    base = closure(Path(sysconfig.get_path("purelib")), BASE)
    names = [dist.metadata["Name"] for dist in base]
    print(f"+ the base image's stand-in, from {DEV_VENV.name}: " + ", ".join(names), flush=True)
    # the venv's own copy of a distribution gives way to .venv's (setuptools: torch needs >=77)
    fresh = {
        dist.metadata["Name"].lower() for dist in importlib.metadata.distributions(path=[str(site)])
    }
    overlap = [name for name in names if name.lower() in fresh and name.lower() != "pip"]
    if overlap:
        run(
            "making room for the base image's copies",
            [*pip, "uninstall", "--quiet", "-y", *overlap],
        )
    try:
        count = link_distributions(base, site)
    except OSError as error:
        raise StepError(f"linking the base image's stand-in into {site}: {error}") from None
    print(f"  ({count} files linked, {time.monotonic() - began:.0f} s)", flush=True)

    run(
        f"installing {lock} with --no-deps (a pin that does not exist, or no av2 wheel in {WHEELS})",
        [
            *pip,
            "install",
            "--quiet",
            "--no-compile",
            "--no-deps",
            "--find-links",
            WHEELS,
            "-r",
            lock,
        ],
    )
    run(
        f"pip check after the lock ({lock} is inconsistent, or does not fit this torch)",
        [*pip, "check"],
    )
    pins = [arg for name, found in versions.items() for arg in (f"--{name}", found)]
    run(
        "docker/image_check.py installed (one OpenCV; cv2, av2 and nuscenes import; torch kept)",
        [python, "docker/image_check.py", "installed", *pins],
    )
    run(
        "pip install --no-deps -e . (the project)",
        [*pip, "install", "--quiet", "--no-deps", "-e", "."],
    )
    run(
        "pip check with the project (a dependency of pyproject.toml missing from the lock, or "
        "pinned outside its range)",
        [*pip, "check"],
    )
    run("queryocc-cli --help", [venv / "bin" / "queryocc-cli", "--help"], stdout=subprocess.DEVNULL)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="docker/lock_check.py", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--lock", type=Path, default=ROOT / "docker" / "requirements.lock")
    parser.add_argument("--venv", type=Path, default=ROOT / "build" / "lock-venv")
    args = parser.parse_args(argv)
    if Path(sys.prefix).resolve() != DEV_VENV.resolve():
        dev_python = DEV_VENV / "bin" / "python"
        if not dev_python.is_file():
            print(f"lock check FAILED: no {dev_python} (`make install` first)", file=sys.stderr)
            return 1
        os.execv(dev_python, [str(dev_python), __file__, *argv])
    lock, venv = args.lock.resolve(), args.venv.resolve()
    began = time.monotonic()
    try:
        check(lock, venv)
    except StepError as error:
        print(f"lock check FAILED ({lock}): {error}", file=sys.stderr)
        return 1
    print(
        f"lock check passed: {lock} installs, pip check is clean, image_check and queryocc-cli "
        f"run ({time.monotonic() - began:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
