"""What every console script shares: ``--version``, ``--verbose``/``--quiet`` and logging.

A leaf module (it imports only the package version), so entry points of any stage can use it.

:func:`configure_logging` gives the ``queryocc_pl`` loggers one stderr handler, so that their
messages (the dataset mixture, bad samples, weights warnings, ...) reach users: ``INFO`` by
default, ``DEBUG`` with ``--verbose``, ``WARNING`` with ``--quiet``. Under DDP only global rank 0
logs below ``WARNING`` (``RANK`` / ``LOCAL_RANK`` of torchrun and Lightning's launcher), so a
4-GPU run prints each message once.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from queryocc_pl import __version__

PACKAGE_LOGGER = "queryocc_pl"
_HANDLER_FLAG = "_queryocc_console"


def version_string(prog: str | None = None) -> str:
    """``"<prog> 0.1.0 (queryocc_pl)"`` (without ``prog`` for parsers that prefix it)."""
    return f"{prog + ' ' if prog else ''}{__version__} (queryocc_pl)"


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """``--version`` and a ``-v/--verbose`` | ``-q/--quiet`` pair on a top-level parser."""
    parser.add_argument("--version", action="version", version=version_string(parser.prog))
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument("-v", "--verbose", action="store_true", help="debug messages too")
    verbosity.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")


def global_rank() -> int:
    """This process's global rank from the launcher's environment (0 outside DDP)."""
    for key in ("RANK", "SLURM_PROCID", "LOCAL_RANK"):
        value = os.environ.get(key)
        if value is not None and value.strip().isdigit():
            return int(value)
    return 0


def configure_logging(verbose: bool = False, quiet: bool = False) -> int:
    """One stderr handler on the ``queryocc_pl`` logger; returns the level set.

    Calling it again replaces the handler (tests and in-process demo runs call it repeatedly).
    """
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    if global_rank() != 0:
        level = max(level, logging.WARNING)
    logger = logging.getLogger(PACKAGE_LOGGER)
    for handler in [h for h in logger.handlers if getattr(h, _HANDLER_FLAG, False)]:
        logger.removeHandler(handler)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    setattr(handler, _HANDLER_FLAG, True)
    logger.addHandler(handler)
    logger.setLevel(level)
    return level


def configure_console_logging(args: argparse.Namespace, argv: list[str] | None) -> None:
    """:func:`configure_logging` from ``--verbose``/``--quiet`` when a script's ``main`` runs as
    the console command (``argv`` None: read from ``sys.argv``); a ``main(argv)`` called in-process
    (tests, another program) leaves the caller's logging as it is."""
    if argv is None:
        configure_logging(
            bool(getattr(args, "verbose", False)), bool(getattr(args, "quiet", False))
        )
