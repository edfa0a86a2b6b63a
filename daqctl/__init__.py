"""daqctl: hardware control of stick-slip micro-conveyors of digital electromagnetic actuators.

The packages and what each owns: docs/architecture.md. :func:`names_on_first_use` is how a
package's ``__init__`` (its public face) hands on its names without importing them up front.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping


def names_on_first_use(package: str, where: Mapping[str, str]) -> Callable[[str], object]:
    """A module ``__getattr__`` (PEP 562) that imports ``package.<where[name]>`` when ``name`` is first read.

    Why: a face that imported its modules up front would make every import of one name pay for
    the whole package (numba for the interlocks' scan, rich for a progress bar), and the CLI's
    ``--version`` or the watchdog's start would wait for what they never use.
    """

    def load(name: str) -> object:
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{package}.{module}"), name)

    return load
