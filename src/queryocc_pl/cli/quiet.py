"""Third-party console messages that a user cannot act on, turned off where they are made.

:func:`quiet_third_party` runs at every ``queryocc-cli`` start (:func:`~queryocc_pl.cli.main.
cli_main`, so also ``make demo`` and ``queryocc-viz --config``); it is idempotent:

* Lightning's advertisements, ``💡 Tip: For seamless cloud logging and experiment tracking, try
  installing [litlogger]...`` (each Trainer without a ``LitLogger``) and ``💡 Tip: ... try
  installing [litmodels]...`` (a Trainer that adds its own ``ModelCheckpoint``). Lightning has no
  switch for them: they are INFO records of the logger ``lightning.pytorch.utilities.rank_zero``,
  and a filter on that logger drops the records that start with ``💡 Tip:``. Its other messages
  (``GPU available``, ``Trainer.fit stopped``, the logging-interval warning) stay.
* Deprecation warnings raised inside Lightning about its own use of torch, which only a Lightning
  release can fix (:data:`LIBRARY_DEPRECATIONS`): one ``warnings.filterwarnings`` each, by
  category, module and message. Every other warning is shown as before.

With debug logging (``QUERYOCC_LOG=debug``, ``-v``) nothing is filtered: the libraries print
what they print.

:func:`prepare_wandb_loggers` runs on the built trainer, before ``wandb.init``:

* Lightning's ``WandbLogger`` passes ``anonymous=None`` to ``wandb.init``, and wandb (>= 0.23)
  warns ``The anonymous setting has no effect and will be removed in a future version.`` for any
  value given. A ``None`` (the logger's default, which means "not set") is removed from the
  logger's ``wandb.init`` arguments.
* wandb looks for the git repository from the run folder (the logger's ``save_dir``) before it
  creates it: a fresh run warned ``git root <save_dir> does not exist`` and recorded no git
  commit. The folder is created first, so the run records the commit of the checkout.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path
from typing import Any, Final

from queryocc_pl.console import PACKAGE_LOGGER

#: the logger of Lightning's ``rank_zero_info`` (its advertisements among its messages)
LIGHTNING_RANK_ZERO_LOGGER: Final[str] = "lightning.pytorch.utilities.rank_zero"
#: how Lightning's advertisements start
LIGHTNING_TIP_PREFIX: Final[str] = "💡 Tip:"
#: (category, module regex, message regex) of the deprecations inside a library that only the
#: library can fix
LIBRARY_DEPRECATIONS: Final[tuple[tuple[type[Warning], str, str], ...]] = (
    # torch deprecated LeafSpec (a FutureWarning); lightning 2.6's own pytree helper builds one
    (
        FutureWarning,
        r"lightning\.pytorch\.utilities\._pytree",
        r"`isinstance\(treespec, LeafSpec\)` is deprecated",
    ),
)


class _DropLightningTips(logging.Filter):
    """Drops Lightning's ``💡 Tip: ...`` records."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith(LIGHTNING_TIP_PREFIX)


_TIP_FILTER: Final = _DropLightningTips()


def quiet_third_party() -> bool:
    """Filter the messages of the module docstring; False (nothing done) under debug logging."""
    if logging.getLogger(PACKAGE_LOGGER).isEnabledFor(logging.DEBUG):
        return False
    logging.getLogger(LIGHTNING_RANK_ZERO_LOGGER).addFilter(_TIP_FILTER)  # once: same object
    for category, module, message in LIBRARY_DEPRECATIONS:
        # an identical filter is replaced, not added again
        warnings.filterwarnings("ignore", message=message, category=category, module=module)
    return True


def prepare_wandb_loggers(loggers: list[Any]) -> None:
    """Before ``wandb.init``: each ``WandbLogger``'s ``anonymous=None`` removed and its save
    folder created (see the module docstring)."""
    from lightning.pytorch.loggers import WandbLogger

    for logger in loggers:
        if not isinstance(logger, WandbLogger) or getattr(logger, "_experiment", None) is not None:
            continue  # not wandb, or its run exists already
        init_args = getattr(logger, "_wandb_init", None)  # Lightning's wandb.init(**kwargs)
        # None means "not set", but wandb warns about any value given
        if isinstance(init_args, dict) and init_args.get("anonymous", False) is None:
            del init_args["anonymous"]
        if logger.save_dir:
            Path(logger.save_dir).mkdir(parents=True, exist_ok=True)
