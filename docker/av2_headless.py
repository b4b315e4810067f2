"""Build ``av2==0.3.6+headless``: PyPI's av2 0.3.6 wheel with ``opencv-python`` -> ``-headless``.

Why: nuscenes-devkit 1.2.0 (the only release that takes matplotlib >= 3.6, i.e. the only one with
wheels for Python 3.11) requires ``opencv-python-headless``, and every av2 release (0.1.0 ...
0.3.6, and upstream main) requires ``opencv-python``. Both distributions install the same
``cv2/`` folder, so together they overwrite each other, and ``pip check`` is clean with both
installed and broken with either alone. av2 only needs ``cv2`` (it never opens a window), so this
script takes av2's own wheel, unchanged except for two lines of ``METADATA`` (that requirement,
and the version, which gets the PEP 440 local label ``+headless`` that marks a downstream-patched
build), and the regenerated ``RECORD``. The download is checked against the sha256 digests PyPI
lists for av2 0.3.6, so the binary is upstream's, byte for byte.

``pyproject.toml`` asks for ``av2==0.3.6+headless``: pip takes it from ``--find-links OUT`` (the
Makefile and docker/Dockerfile pass it), and without the folder pip refuses to resolve instead of
installing the second OpenCV. The output is deterministic (same zip entries, order and dates).

Usage: ``python docker/av2_headless.py OUT [PIP-DOWNLOAD-OPTIONS]`` (prints the wheel's path and
reuses one already in OUT); by default the wheel for this interpreter and platform, or for another
one with e.g. ``--python-version 3.11 --platform manylinux2014_x86_64`` (docker/lock.py does).
"""

from __future__ import annotations

import base64
import hashlib
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

VERSION = "0.3.6"
LOCAL = "headless"
#: sha256 of PyPI's av2 0.3.6 wheels (cp310-cp312, manylinux x86_64 and aarch64)
UPSTREAM_SHA256 = (
    "ffcf71c1338b9b97dd9a77b1c4cbafcf2db095901d64fdf64192116233101f87",  # cp310 x86_64
    "ee76d69ae55a68814ba226ca0ae2a3ecdb889fffaef5a01635e99a8ab664e714",  # cp310 aarch64
    "86f47fcf220ca0c2c95ccbc60154bc984907c6cb0a4933fc884f8d1c79bb58c3",  # cp311 x86_64
    "c13268a6bf4c8df1e9bad184a3df114e06bbadcb776ae774a16533027dedeffb",  # cp311 aarch64
    "d12bcb8e1f608a82d69753e696698c95b59e14068650191741ef3fa17d3e49c9",  # cp312 x86_64
    "ec4379b8d2aab88b1f4b8fbe97239cd40a6fe18b78c2c592617f57d29e962e59",  # cp312 aarch64
)
REQUIREMENT_FROM = "Requires-Dist: opencv-python"
REQUIREMENT_TO = "Requires-Dist: opencv-python-headless"


def _record_hash(data: bytes) -> str:
    digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=")
    return "sha256=" + digest.decode()


def patch(wheel: Path, out_dir: Path) -> Path:
    """Write the ``+headless`` copy of the upstream av2 ``wheel`` into ``out_dir``."""
    old_info = f"av2-{VERSION}.dist-info/"
    new_info = f"av2-{VERSION}+{LOCAL}.dist-info/"
    prefix = f"av2-{VERSION}-"
    if not wheel.name.startswith(prefix):
        raise SystemExit(f"{wheel.name}: not an av2 {VERSION} wheel")
    target = out_dir / wheel.name.replace(prefix, f"av2-{VERSION}+{LOCAL}-", 1)
    records = []
    partial = target.with_suffix(".partial")
    with zipfile.ZipFile(wheel) as src, zipfile.ZipFile(partial, "w") as dst:
        for info in src.infolist():
            name = info.filename
            if not name.startswith(old_info):
                data = src.read(info)
            elif name == old_info + "RECORD":
                continue  # rewritten below, last, as the wheel spec places it
            elif name == old_info + "METADATA":
                lines = src.read(info).decode().split("\n")
                if lines.count(REQUIREMENT_FROM) != 1 or lines.count(f"Version: {VERSION}") != 1:
                    raise SystemExit(f"{wheel.name}: METADATA is not the expected av2 {VERSION}")
                lines = [
                    REQUIREMENT_TO
                    if line == REQUIREMENT_FROM
                    else f"Version: {VERSION}+{LOCAL}"
                    if line == f"Version: {VERSION}"
                    else line
                    for line in lines
                ]
                data = "\n".join(lines).encode()
            else:
                data = src.read(info)
            if name.startswith(old_info):
                name = new_info + name[len(old_info) :]
            copy = zipfile.ZipInfo(name, date_time=info.date_time)
            copy.compress_type = info.compress_type
            copy.external_attr = info.external_attr
            dst.writestr(copy, data)
            records.append(f"{name},{_record_hash(data)},{len(data)}")
        records.append(f"{new_info}RECORD,,")
        record = zipfile.ZipInfo(new_info + "RECORD", date_time=(1980, 1, 1, 0, 0, 0))
        record.compress_type = zipfile.ZIP_DEFLATED
        dst.writestr(record, "\n".join(records) + "\n")
    partial.replace(target)
    return target


def main(argv: list[str]) -> int:
    if not argv or argv[0].startswith("-"):
        print("usage: python docker/av2_headless.py OUT [PIP-DOWNLOAD-OPTIONS]", file=sys.stderr)
        return 2
    out_dir, pip_options = Path(argv[0]), argv[1:]
    out_dir.mkdir(parents=True, exist_ok=True)
    existing = sorted(out_dir.glob(f"av2-{VERSION}+{LOCAL}-*.whl"))
    if existing:
        print(existing[0])
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        requirement = Path(tmp) / "av2.txt"
        hashes = " ".join(f"--hash=sha256:{h}" for h in UPSTREAM_SHA256)
        requirement.write_text(f"av2=={VERSION} {hashes}\n")
        # the wheel for this interpreter and platform (or pip_options'), hash-checked by pip
        command = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", *pip_options]
        command += ["--only-binary=:all:", "--require-hashes", "-r", str(requirement), "-d", tmp]
        subprocess.run(
            command,
            check=True,
            timeout=600,
        )
        (wheel,) = Path(tmp).glob(f"av2-{VERSION}-*.whl")
        print(patch(wheel, out_dir))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
