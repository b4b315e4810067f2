"""Datamodules that generate their simtown world when it is missing (the demo configs use them).

``configs/demo.yaml`` uses :class:`SimtownDataModule` and ``configs/demo-mixed.yaml``
:class:`SimtownMixedDataModule`, so that a fresh clone needs no prior step:
``queryocc-cli fit --config configs/demo.yaml`` generates the demo's world at ``dataroot`` in
``prepare_data`` (Lightning runs it once per node, before ``setup`` on any rank), exactly the world
``make demo`` and ``queryocc-sim --out data/simtown`` make, and skips that when it is there.
The generator depends on the data stage, never the reverse: ``queryocc_pl`` does not import
``simtown``.
"""

from __future__ import annotations

from typing import Any

from queryocc_pl.data.mixed_datamodule import MixedDataModule
from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
from simtown.exports import SimtownSpec, SimtownWorld, ensure_simtown, ensure_simtown_nuscenes


class SimtownDataModule(NuScenesDataModule):
    """:class:`NuScenesDataModule` over a simtown world generated at ``dataroot`` when missing.

    Args:
        dataroot: where the world is (or is written); a world of other parameters there is an
            error, never overwritten.
        prepare_simtown: the world to generate; ``None`` = use ``dataroot`` as it is.
        version: the tables' version folder (simtown writes ``v1.0-simtown``).
        **kwargs: every other :class:`NuScenesDataModule` argument.
    """

    def __init__(
        self,
        dataroot: str,
        prepare_simtown: SimtownWorld | None = None,
        version: str = "v1.0-simtown",
        **kwargs: Any,
    ) -> None:
        super().__init__(dataroot=dataroot, version=version, **kwargs)
        self.prepare_simtown = prepare_simtown

    def prepare_data(self) -> None:
        super().prepare_data()
        if self.prepare_simtown is not None:
            ensure_simtown_nuscenes(
                self.dataroot, self.prepare_simtown.config(), self.prepare_simtown.workers
            )


class SimtownMixedDataModule(MixedDataModule):
    """:class:`MixedDataModule` whose simtown formats are generated in ``prepare_data`` when
    missing, before the children's own ``prepare_data``.

    Args:
        prepare_simtown: the formats to generate (under ``prepare_simtown.root``; point the
            children's roots there); ``None`` = use the children's folders as they are.
        **kwargs: every :class:`MixedDataModule` argument.
    """

    def __init__(self, prepare_simtown: SimtownSpec | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.prepare_simtown = prepare_simtown

    def prepare_data(self) -> None:
        if self.prepare_simtown is not None:
            ensure_simtown(self.prepare_simtown)
        super().prepare_data()
