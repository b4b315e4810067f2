"""``queryocc-cli``'s one error path for users: an input error exits 2 with its message alone.

An input error is a :class:`~queryocc_pl.errors.QueryOccInputError` (a data file, a table
record, a checkpoint or a config value the package refused, the message naming it), raised
directly or as the cause of the exception that reached the entry point (jsonargparse wraps the
errors of the classes it instantiates). Raised in a DataLoader worker, torch re-raises it in the
main process with the same type and the worker's traceback as its message; the message is cut
back to the original one. Every other exception is a bug and keeps its traceback;
``QUERYOCC_DEBUG=1`` shows the traceback of input errors too.

Under a multi-process launch (torchrun, ``WORLD_SIZE`` > 1), a rank whose peer stopped (an input
error on that rank, a crash, a kill) fails in its next collective with the transport's
"connection closed by peer"; that rank prints one line saying so and exits 1, the failed rank's
own message (or traceback) being the one that explains (:func:`peer_failure_of`).
"""

from __future__ import annotations

import os
import re
import sys
from typing import Final

from queryocc_pl.console import global_rank
from queryocc_pl.errors import QueryOccInputError

#: set to 1 to see the traceback of an input error (a bug always shows its traceback)
DEBUG_ENV: Final[str] = "QUERYOCC_DEBUG"
#: the exit status of an input error (argparse's, as jsonargparse's own errors)
INPUT_ERROR_STATUS: Final[int] = 2
#: how torch's DataLoader re-raises a worker's exception: its message holds the traceback
_WORKER_TRACEBACK: Final[str] = "Original Traceback (most recent call last):"
_SUBCOMMANDS: Final[tuple[str, ...]] = ("fit", "validate", "test", "predict")
#: how a collective reports a peer that went away (gloo's TCP transport; NCCL's watchdog)
_PEER_GONE: Final[re.Pattern[str]] = re.compile(
    r"connection (?:closed|reset) by peer|remote (?:worker|process) (?:crash|exit)", re.IGNORECASE
)
#: the exit status of a rank that stopped because a peer did
PEER_FAILURE_STATUS: Final[int] = 1


def debug_requested() -> bool:
    """``QUERYOCC_DEBUG`` is set to something other than ``0``/empty."""
    return os.environ.get(DEBUG_ENV, "").strip() not in ("", "0")


def input_error_of(err: BaseException) -> QueryOccInputError | None:
    """``err`` if it is an input error, else the first input error among its causes
    (``raise ... from``); None for a bug."""
    seen: set[int] = set()
    current: BaseException | None = err
    while current is not None and id(current) not in seen:
        if isinstance(current, QueryOccInputError):
            return current
        seen.add(id(current))
        current = current.__cause__
    return None


def input_error_message(err: QueryOccInputError) -> str:
    """The error's own message (a DataLoader worker's traceback cut off)."""
    text = str(err)
    if _WORKER_TRACEBACK in text:
        name = re.escape(type(err).__name__)
        lines = list(re.finditer(rf"^(?:[\w.]+\.)?{name}: ", text, re.MULTILINE))
        if lines:
            text = text[lines[-1].end() :]
    return text.strip()


def report_input_error(err: QueryOccInputError, argv: list[str]) -> int:
    """Print ``queryocc-cli <subcommand>: error: <message>`` and the debug hint to stderr;
    :data:`INPUT_ERROR_STATUS`. Every rank prints (an input error may be one rank's alone)."""
    subcommand = next((a for a in argv[:1] if a in _SUBCOMMANDS), None)
    prog = "queryocc-cli" + (f" {subcommand}" if subcommand else "")
    rank = global_rank()
    where = f" (rank {rank})" if rank else ""
    print(f"{prog}: error{where}: {input_error_message(err)}", file=sys.stderr, flush=True)
    print(f"{prog}: ({DEBUG_ENV}=1 shows the traceback)", file=sys.stderr, flush=True)
    return INPUT_ERROR_STATUS


def peer_failure_of(err: BaseException) -> str | None:
    """The first line of ``err`` when it is a collective that failed because another rank of a
    multi-process launch went away; None otherwise (a single process, or any other error)."""
    if int(os.environ.get("WORLD_SIZE", "1") or 1) < 2:
        return None
    seen: set[int] = set()
    current: BaseException | None = err
    while current is not None and id(current) not in seen:
        if isinstance(current, RuntimeError) and _PEER_GONE.search(str(current)):
            lines = str(current).strip().splitlines()
            return lines[0] if lines else type(current).__name__
        seen.add(id(current))
        current = current.__cause__ or current.__context__
    return None


def report_peer_failure(line: str, argv: list[str]) -> int:
    """One line: this rank stopped because another did; :data:`PEER_FAILURE_STATUS`."""
    subcommand = next((a for a in argv[:1] if a in _SUBCOMMANDS), None)
    prog = "queryocc-cli" + (f" {subcommand}" if subcommand else "")
    print(
        f"{prog}: stopped (rank {global_rank()}): another process of this launch went away; its "
        f"own error says why ({line})",
        file=sys.stderr,
        flush=True,
    )
    return PEER_FAILURE_STATUS
