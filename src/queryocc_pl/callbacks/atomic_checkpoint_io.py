"""``AtomicCheckpointIO``: checkpoints written to a temporary file beside the target, then renamed.

Lightning's ``TorchCheckpointIO`` writes through fsspec, whose local "transaction" writes to a
temporary file in the system temp folder and then moves it: across file systems (``/tmp`` on
tmpfs, outputs on a disk or a network share) the move is a copy, and a kill during the copy leaves a
truncated ``last.ckpt``; the file also gets mode 0600 whatever the umask. Here the checkpoint is
``torch.save``-d into a temporary file in the destination folder (honouring the umask), flushed
to disk, and ``os.replace``-d over the target: at any moment the target is either the previous
complete checkpoint or the new complete one. Remote URLs (``s3://``...) keep Lightning's path.

A write that fails (disk full, no permission, a file size limit) raises
:class:`~queryocc_pl.errors.OutputWriteError` naming the checkpoint and the reason (``ENOSPC``
with the free space, ``EACCES``, ``EFBIG`` at the process's ``ulimit -f``), instead of
``torch.save``'s ``basic_ios::clear: iostream error``; the previous checkpoint is left as it was.

Set it in a config with::

    trainer:
      plugins:
        - class_path: queryocc_pl.callbacks.AtomicCheckpointIO
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path
from typing import Any, Final

import torch
from fsspec.utils import get_protocol
from lightning.pytorch.plugins.io import TorchCheckpointIO

from queryocc_pl.atomic_io import atomic_path
from queryocc_pl.errors import OutputWriteError

#: below this much free space a failed write is taken for a full disk
FULL_DISK_BYTES: Final[int] = 64 * 2**20


#: a write stopped by RLIMIT_FSIZE ends within this much of the limit (the writer's buffer)
FILE_LIMIT_SLACK_BYTES: Final[int] = 64 * 2**10


def file_size_limit() -> int | None:
    """The soft ``RLIMIT_FSIZE`` of this process in bytes; None when unlimited (or unknown)."""
    try:
        import resource
    except ImportError:  # not POSIX
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    return None if soft == resource.RLIM_INFINITY else int(soft)


def write_error(target: Path, err: BaseException, partial: Path | None = None) -> OutputWriteError:
    """``err`` (an ``OSError``, or ``torch.save``'s ``RuntimeError``) as a message naming
    ``target`` and the reason; ``partial`` is the temp file being written (still on disk)."""
    code = getattr(err, "errno", None)
    folder = next(p for p in (target.parent, *target.parent.parents) if p.is_dir())
    free = shutil.disk_usage(folder).free
    if code is None:  # torch's stream writer says nothing useful: find the reason
        if free < FULL_DISK_BYTES:
            code = errno.ENOSPC
        elif not os.access(folder, os.W_OK):
            code = errno.EACCES
    written = partial.stat().st_size if partial is not None and partial.is_file() else 0
    size_limit = file_size_limit()
    if code is None and size_limit is not None and written >= size_limit - FILE_LIMIT_SLACK_BYTES:
        code = errno.EFBIG  # the process's RLIMIT_FSIZE (`ulimit -f`): Python ignores SIGXFSZ
    if code == errno.EFBIG and size_limit is not None:
        reason = (
            f"the file size limit of this process (ulimit -f: {size_limit} bytes) was reached "
            f"after {written} bytes (EFBIG)"
        )
    elif code == errno.ENOSPC:
        reason = f"no space left on device (ENOSPC): {free / 2**20:.0f} MiB free in {folder}"
        reason += f" after {written / 2**20:.0f} MiB of the checkpoint" if written else ""
    elif code in (errno.EACCES, errno.EPERM, errno.EROFS):
        reason = f"no permission to write in {folder} ({errno.errorcode[code]})"
    elif code is not None:
        reason = f"{errno.errorcode.get(code, code)}: {os.strerror(code)}"
    else:
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return OutputWriteError(
        f"checkpoint {target} cannot be written: {reason}; the previous checkpoint there (if "
        "any) is unchanged"
    )


class AtomicCheckpointIO(TorchCheckpointIO):
    """``TorchCheckpointIO`` whose local saves are atomic (temp file + ``os.replace``)."""

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None
    ) -> None:
        if storage_options is not None:
            raise TypeError(
                "AtomicCheckpointIO.save_checkpoint takes no storage_options, got "
                f"{storage_options!r}"
            )
        if get_protocol(str(path)) != "file":  # s3://, gs://, ...: Lightning's fsspec write
            super().save_checkpoint(checkpoint, path)
            return
        target = Path(path)
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(target) as tmp:
                try:
                    torch.save(checkpoint, tmp)
                except (OSError, RuntimeError) as err:
                    raise write_error(target, err, tmp) from err
        except OutputWriteError:
            raise
        except OSError as err:  # the folder, the temp file or the rename
            raise write_error(target, err) from err
