"""Package attributes imported on first use (PEP 562), so that ``entl --help`` and the CLI's
argument parsing do not pay seconds for torch, SciPy or zarr that only the commands need."""

from __future__ import annotations

import importlib
import sys


def lazy_exports(package: str, names: dict[str, str]):
    """A module ``__getattr__`` for ``package``: ``names`` maps an attribute to the submodule that
    defines it; the submodule is imported when the attribute is first read, and the value kept."""

    def __getattr__(attr: str):
        if attr not in names:
            raise AttributeError(f"module {package!r} has no attribute {attr!r}")
        value = getattr(importlib.import_module(f"{package}.{names[attr]}"), attr)
        setattr(sys.modules[package], attr, value)
        return value

    return __getattr__
