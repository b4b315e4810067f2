"""The exceptions that mean "the input is wrong", not "the code is wrong".

A :class:`QueryOccInputError` is raised where the package validates what a user gave it: a data
file (image, lidar sweep, pseudo-label entry, ``labels.npz``), a dataset table record, a
checkpoint or a configuration value. Its message names the file (and the record or key) and what
was expected. ``queryocc-cli`` prints that message alone and exits 2
(:func:`queryocc_pl.cli.main.main`); any other exception is a bug and keeps its traceback.

The subclasses keep the builtin type their callers already catch (``OSError`` for an
unreadable image, ``FileNotFoundError`` for a missing file, ``KeyError`` for a missing record),
so ``except OSError`` and the ``on_bad_sample: skip`` handling see them as before.

A leaf module: it imports nothing of the package, so every stage may raise these.
"""

from __future__ import annotations


class QueryOccInputError(ValueError):
    """Wrong input: a file, a record, a checkpoint or a config value (the message names it)."""


class InputFileError(QueryOccInputError, OSError):
    """A data file exists but cannot be read or decoded (a corrupt image, a truncated array)."""


class InputFileMissingError(QueryOccInputError, FileNotFoundError):
    """A file the configuration needs is not there."""


class InputRecordMissingError(QueryOccInputError, KeyError):
    """A record (sample token, table entry) that another record refers to is missing."""

    def __str__(self) -> str:
        # KeyError quotes its argument (repr); the message reads as a sentence
        return str(self.args[0]) if self.args else ""


class ConfigError(QueryOccInputError):
    """A configuration value, or a combination of values, that cannot work (names the keys).

    ``keys`` are the settings at fault, relative to the object that raised (``("source",
    "render_rays")`` of a supervision block): ``queryocc-cli`` adds which config file or
    command-line argument set each one.
    """

    def __init__(self, message: str, keys: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.keys = tuple(keys)


class CheckpointError(QueryOccInputError):
    """A ``--ckpt_path`` that is not a Lightning checkpoint, or not one of the configured model."""


class OutputWriteError(QueryOccInputError, OSError):
    """A file the run writes cannot be written (disk full, no permission): the message names the
    file and the reason (``ENOSPC``, ``EACCES``); the machine's state, not a bug."""
