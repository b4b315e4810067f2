"""``queryocc-cli``'s parser errors in one line that names the config key.

jsonargparse reports a bad value as the whole usage (60 lines of options) and, for a value under
``model`` / ``data`` (given by ``class_path``), a tree of the union subtypes it tried::

    error: Parser key "model":
      Does not validate against any of the Union subtypes
      ...
        - Problem with given class_path 'queryocc_pl.model.lightning_module.QueryOccModule':
            Parser key "lr":
              Expected a <class 'float'>. Got value: abc

:class:`QueryOccArgumentParser` (LightningCLI's ``parser_class``) prints instead::

    queryocc-cli fit: error: model.init_args.lr: expected float, got value: abc
    queryocc-cli fit: (queryocc-cli fit --help lists the options; QUERYOCC_DEBUG=1 shows the parser's full message)

and exits 2, as every input error of the CLI does (:mod:`queryocc_pl.cli.user_errors`). With
``QUERYOCC_DEBUG=1``, and whenever jsonargparse parses without exiting (it tries union subtypes
that way), the error is jsonargparse's own.
"""

from __future__ import annotations

import re
import sys
from typing import Final, NoReturn

from lightning.pytorch.cli import LightningArgumentParser

from queryocc_pl.cli.user_errors import DEBUG_ENV, INPUT_ERROR_STATUS, debug_requested
from queryocc_pl.console import global_rank

#: a level of jsonargparse's nested message: ``Parser key "lr":`` (the reason may follow)
_KEY: Final[re.Pattern[str]] = re.compile(r'^(?:- )?Parser key "([^"]+)":\s*(.*)$')
#: the lines of the union report that are no reason
_FRAME: Final[tuple[str, ...]] = ("Does not validate", "Subtypes:", "Errors:", "- Problem with")
#: top-level keys given by class_path: their arguments live under ``init_args``
_CLASS_PATH_KEYS: Final[frozenset[str]] = frozenset({"model", "data"})


def condensed_message(message: str) -> str:
    """jsonargparse's error ``message`` as ``<dotted key>: <reason>`` (the first reason of the
    first subtype tried); the message unchanged when it names no key."""
    path: list[str] = []
    reason = None
    for line in message.splitlines():
        text = line.strip()
        found = _KEY.match(text)
        if found:
            key, rest = found.groups()
            path.extend([key, "init_args"] if not path and key in _CLASS_PATH_KEYS else [key])
            if rest:
                reason = rest
                break
            continue
        if path and text and not text.startswith(_FRAME):
            reason = text
            break
    if not path or reason is None:
        return message.strip()
    reason = re.sub(r"<class '(?:[\w.]+\.)?(\w+)'>", r"\1", reason)
    reason = reason.replace("Expected a ", "expected ", 1).replace(". Got value:", ", got value:")
    return f"{'.'.join(path)}: {reason}"


class QueryOccArgumentParser(LightningArgumentParser):
    """LightningCLI's parser with the one-line error of :func:`condensed_message`."""

    def error(self, message: str, ex: Exception | None = None) -> NoReturn:
        if not self.exit_on_error or debug_requested():
            super().error(message, ex)
        prog = self.prog.replace(" [options]", "")
        parser = getattr(ex, "subcommand_parser", None)
        if parser is not None:
            prog = parser.prog.replace(" [options]", "")
        rank = global_rank()
        where = f" (rank {rank})" if rank else ""
        print(f"{prog}: error{where}: {condensed_message(message)}", file=sys.stderr, flush=True)
        print(
            f"{prog}: ({prog} --help lists the options; {DEBUG_ENV}=1 shows the parser's full "
            "message)",
            file=sys.stderr,
            flush=True,
        )
        sys.exit(INPUT_ERROR_STATUS)
