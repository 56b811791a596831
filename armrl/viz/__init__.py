"""Browser views of the arm with meshcat.

:mod:`~armrl.viz.server` runs the meshcat server subprocess, :mod:`~armrl.viz.viewer`
draws a scene (:class:`Viewer`), :mod:`~armrl.viz.live` streams a training run
(:func:`train_view`) and :mod:`~armrl.viz.record` records greedy trials for replays
(:func:`record_trials`).

The names below are imported on first use, so that ``python -m armrl.viz.server``
(the server process) loads its own module only.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from armrl.viz.live import train_view
    from armrl.viz.record import record_trials
    from armrl.viz.server import ViewerError
    from armrl.viz.viewer import Viewer

__all__ = ["Viewer", "ViewerError", "record_trials", "train_view"]

_MODULES = {
    "Viewer": "armrl.viz.viewer",
    "ViewerError": "armrl.viz.server",
    "record_trials": "armrl.viz.record",
    "train_view": "armrl.viz.live",
}


def __getattr__(name: str) -> object:
    """The public names of :data:`__all__`, from their modules."""
    if name not in _MODULES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_MODULES[name]), name)
