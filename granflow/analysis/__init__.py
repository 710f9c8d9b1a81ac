"""Layer 4, analysis: metrics, compare, fitting, tracks, linking, readers.

Pure functions over the data model's datasets; fits call models through
:func:`granflow.plugin.solve.solve` like any user. Importing this package
registers the built-in metrics with the plugin host
(:func:`granflow.plugin.manager.register_core_plugin`).
"""

from __future__ import annotations

from granflow.analysis import _builtin_metrics
from granflow.plugin.manager import register_core_plugin

register_core_plugin("granflow.metrics", _builtin_metrics, "granflow.metrics (granflow core)")
