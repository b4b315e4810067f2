"""The suite's jaxtyping/beartype shape checks (pyproject's ``addopts``) switched off for a block:
for a test of the hand-written checks production relies on, and for ``torch.export`` tracing
(symbolic sizes, ``torch.SymInt``, which an ``int`` annotation refuses). Importable from every
test folder (``tests/conftest.py`` puts this folder on ``sys.path``)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


@contextlib.contextmanager
def shape_checks_off() -> Iterator[None]:
    import jaxtyping

    was = jaxtyping.config.jaxtyping_disable
    jaxtyping.config.update("jaxtyping_disable", True)
    try:
        yield
    finally:
        jaxtyping.config.update("jaxtyping_disable", was)
