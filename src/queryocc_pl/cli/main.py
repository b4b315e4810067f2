"""``queryocc-cli``: the LightningCLI entry point (``fit``, ``validate``, ``test``, ``predict``).

Configs follow the Lightning layout ``seed_everything / trainer / model / data``. ``model`` and
``data`` are given by ``class_path`` (subclass mode), so any LightningModule / LightningDataModule
of the project — or of a user's package — can be chosen from YAML alone::

    queryocc-cli fit --config configs/demo.yaml
    queryocc-cli test --config configs/demo.yaml --ckpt_path best
"""

from __future__ import annotations

import os
from typing import Any

from lightning.pytorch import LightningDataModule, LightningModule
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI


class QueryOccCLI(LightningCLI):
    """LightningCLI with the project's defaults (subclass mode for model and data)."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        # Values shared by data and model are linked here as the components that need them
        # appear (see `configs/`); nothing is linked yet at the foundation level.
        super().add_arguments_to_parser(parser)


def cli_main(args: list[str] | dict[str, Any] | None = None, run: bool = True) -> QueryOccCLI:
    """Build (and by default run) the CLI; tests pass ``args`` instead of using ``sys.argv``."""
    os.environ.setdefault("WANDB_MODE", "offline")
    return QueryOccCLI(
        model_class=LightningModule,
        datamodule_class=LightningDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        save_config_kwargs={"overwrite": True},
        args=args,
        run=run,
        auto_configure_optimizers=False,
    )


if __name__ == "__main__":
    cli_main()
