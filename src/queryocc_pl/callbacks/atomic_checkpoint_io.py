"""``AtomicCheckpointIO``: checkpoints written to a temporary file beside the target, then renamed.

Lightning's ``TorchCheckpointIO`` writes through fsspec, whose local "transaction" writes to a
temporary file in the system temp folder and then moves it: across file systems (``/tmp`` on
tmpfs, outputs on a disk or a network share) the move is a copy, and a kill during the copy leaves a
truncated ``last.ckpt``; the file also gets mode 0600 whatever the umask. Here the checkpoint is
``torch.save``-d into a temporary file in the destination folder (honouring the umask), flushed
to disk, and ``os.replace``-d over the target: at any moment the target is either the previous
complete checkpoint or the new complete one. Remote URLs (``s3://``...) keep Lightning's path.

Set it in a config with::

    trainer:
      plugins:
        - class_path: queryocc_pl.callbacks.AtomicCheckpointIO
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from lightning.fabric.utilities.cloud_io import _is_local_file_protocol
from lightning.pytorch.plugins.io import TorchCheckpointIO

from queryocc_pl.atomic_io import atomic_path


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
        if not _is_local_file_protocol(path):
            super().save_checkpoint(checkpoint, path)
            return
        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(target) as tmp:
            torch.save(checkpoint, tmp)
