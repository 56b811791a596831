"""The training session of ``armrl train``: progress, signals, resume rules and the cycle loop."""

from __future__ import annotations

PROGRESS_STEPS = 2000  # control steps between two updates of the progress line
