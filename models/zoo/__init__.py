"""The model zoo: :mod:`.registry` (the one table of names, builders, descriptions) and :mod:`.build`
(``build_model(cfg, …) -> (model, criterion)``, ``fit_buffers``).

Importing this package imports no torch: the CLI lists the names from the registry at start, and
``build_model`` and the rest load :mod:`.build` (and torch) on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .registry import MODEL_NAMES, MODELS, NEEDS_FIT, ModelEntry, model_entry, register_model

if TYPE_CHECKING:
    from .build import FitData, ZooModel, build_model, count_parameters, fit_buffers

_LAZY = ("FitData", "ZooModel", "build_model", "count_parameters", "fit_buffers")

__all__ = [
    "MODELS",
    "MODEL_NAMES",
    "NEEDS_FIT",
    "ModelEntry",
    "model_entry",
    "register_model",
    "FitData",
    "ZooModel",
    "build_model",
    "count_parameters",
    "fit_buffers",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from . import build

        return getattr(build, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
