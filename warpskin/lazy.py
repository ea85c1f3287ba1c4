"""Package attributes imported at their first use (PEP 562), so that importing a package stays
light: ``import warpskin`` loads neither Warp nor OpenUSD, and a job reads
``warpskin.ssdr.stopping`` before it forks its helper process."""

from __future__ import annotations

from importlib import import_module
from typing import Callable


def lazy_attributes(package: str, table: dict[str, str], namespace: dict) -> Callable[[str], object]:
    """A module ``__getattr__`` for ``package``: attribute ``name`` is imported from module
    ``table[name]`` at its first use and kept in ``namespace`` (the package's globals)."""

    def __getattr__(name: str):
        module = table.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(import_module(module), name)
        namespace[name] = value
        return value

    return __getattr__
