"""The add-on's logger: warnings always reach the console; progress too in background mode."""

from __future__ import annotations

import logging
import sys

LOG = logging.getLogger("ambient_rain")


class _Stderr(logging.StreamHandler):
    """Writes to whatever sys.stderr is at the time (pytest and Blender swap it)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


def console(background: bool) -> None:
    """Print the add-on's messages as 'Ambient Rain: ...' on stderr: INFO and above in background
    mode (bake progress in a batch render's log), warnings otherwise. Idempotent."""
    if not any(getattr(h, "_ambient_rain", False) for h in LOG.handlers):
        h = _Stderr()
        h.setFormatter(logging.Formatter("Ambient Rain: %(message)s"))
        h._ambient_rain = True
        LOG.addHandler(h)
        LOG.propagate = False
    LOG.setLevel(logging.INFO if background else logging.WARNING)
