"""Shape checks in the suite's subprocesses (``queryocc-cli``, ``torchrun`` workers, the other
console scripts): Python imports this module at start-up when its folder is on ``PYTHONPATH``,
which ``tests/conftest.py`` puts there together with ``QUERYOCC_TEST_JAXTYPING``, the value of
pyproject's ``--jaxtyping-packages`` (packages, then the type checker). It installs the same
jaxtyping import hook that the pytest plugin installs in the test processes."""

import os
import sys

_spec = os.environ.get("QUERYOCC_TEST_JAXTYPING")
if _spec:
    from jaxtyping import install_import_hook

    # the bytecode cache of the suite's processes, PYTHONPYCACHEPREFIX (tests/conftest.py says
    # why), written even where PYTHONDONTWRITEBYTECODE=1
    sys.dont_write_bytecode = False

    _head, _paren, _tail = _spec.partition("(")
    *_packages, _checker = [p.strip() for p in _head.split(",")]
    install_import_hook(_packages, _checker + _paren + _tail)
