"""A checkpoint write that fails says which file and why (a full disk: ENOSPC and the free space;
no permission: EACCES), as an input error (exit 2 through ``queryocc-cli``), instead of
``torch.save``'s ``basic_ios::clear: iostream error``; the previous checkpoint stays."""

from __future__ import annotations

import errno
import shutil
from pathlib import Path
from unittest import mock

import pytest
import torch

from queryocc_pl.callbacks.atomic_checkpoint_io import AtomicCheckpointIO
from queryocc_pl.errors import OutputWriteError

#: what torch.save raises when the stream writer meets a full disk
TORCH_FULL_DISK = RuntimeError("basic_ios::clear: iostream error")


def _make_previous(tmp_path: Path) -> Path:
    target = tmp_path / "checkpoints" / "last.ckpt"
    AtomicCheckpointIO().save_checkpoint({"step": 1}, target)
    return target


def test_full_disk_names_the_checkpoint_and_enospc(tmp_path: Path) -> None:
    target = _make_previous(tmp_path)
    full = shutil._ntuple_diskusage(total=10 * 2**30, used=10 * 2**30, free=2**20)  # type: ignore[attr-defined]
    with (
        mock.patch("torch.save", side_effect=TORCH_FULL_DISK),
        mock.patch("shutil.disk_usage", return_value=full),
        pytest.raises(OutputWriteError) as info,
    ):
        AtomicCheckpointIO().save_checkpoint({"step": 2}, target)
    message = str(info.value)
    assert f"checkpoint {target} cannot be written: no space left on device (ENOSPC)" in message
    assert "1 MiB free" in message
    assert "basic_ios" not in message
    assert torch.load(target, weights_only=True) == {"step": 1}
    assert sorted(p.name for p in target.parent.iterdir()) == ["last.ckpt"]  # no temp file left


def test_no_permission_names_the_folder_and_eacces(tmp_path: Path) -> None:
    target = tmp_path / "checkpoints" / "last.ckpt"
    denied = PermissionError(errno.EACCES, "Permission denied", str(target.parent))
    with (
        mock.patch.object(Path, "mkdir", side_effect=denied),
        pytest.raises(OutputWriteError) as info,
    ):
        AtomicCheckpointIO().save_checkpoint({"step": 2}, target)
    assert isinstance(info.value, OSError)
    message = str(info.value)
    assert f"checkpoint {target} cannot be written: no permission to write in {tmp_path}" in message
    assert "(EACCES)" in message
