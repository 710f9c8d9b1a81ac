"""The pluggy markers of the ``granflow`` project."""

from __future__ import annotations

import pluggy

__all__ = ["PROJECT", "hookimpl", "hookspec"]

#: Project name: the pluggy manager, the markers and the entry-point group.
PROJECT = "granflow"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)
