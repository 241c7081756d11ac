"""Module-level ``__getattr__`` for the modules that moved into :mod:`sb3_vbppe.rollout` (kept for one release)."""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable
from typing import Any


def moved(old_module: str, new_names: dict[str, str]) -> Callable[[str], Any]:
    """
    A module ``__getattr__`` that finds each name of ``new_names`` (name -> new module) in its new module, warning once
    per access with a ``DeprecationWarning`` that names the new place.
    """

    def __getattr__(name: str) -> Any:
        if name not in new_names:
            raise AttributeError(f"module {old_module!r} has no attribute {name!r}")
        new_module = new_names[name]
        warnings.warn(
            f"{old_module}.{name} moved to {new_module}.{name}; the old name goes in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module(new_module), name)

    return __getattr__
