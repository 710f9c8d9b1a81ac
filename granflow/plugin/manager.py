"""Plugin discovery: a tolerant entry-point loader around a pluggy manager.

Loading order:

1. entry points of the ``granflow`` group (unless
   ``GRANFLOW_DISABLE_PLUGIN_AUTOLOAD=1``), each loaded in its own
   ``try``: a broken plugin gives a :class:`GranflowPluginWarning` naming it,
   its distribution and the error, and the others keep working;
2. the built-in fallback :data:`BUILTIN_PLUGINS` for any built-in not yet
   registered (source checkouts without entry points);
3. each plugin's hooks, called one plugin at a time so errors and conflicts
   name the plugin that caused them.

``GRANFLOW_STRICT_PLUGINS=1`` turns every load failure into a
:class:`PluginError`. ``GRANFLOW_BLOCK_PLUGINS=a,b`` blocks plugins by name.
"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import warnings
from collections.abc import Callable
from typing import Any

import pluggy

from granflow.core.env import env_flag, env_list
from granflow.exceptions import GranflowPluginWarning, PluginConflictError, PluginError
from granflow.plugin import hookspecs
from granflow.plugin._hooks import PROJECT
from granflow.plugin.registry import MetricRegistry, ModelRegistry

__all__ = [
    "BUILTIN_PLUGINS",
    "get_metric_registry",
    "get_model_registry",
    "get_plugin_manager",
    "refresh_models",
    "register_core_plugin",
]

#: Built-in plugins: entry-point name -> module. Must equal the
#: ``[project.entry-points.granflow]`` table of pyproject.toml (tested).
BUILTIN_PLUGINS: dict[str, str] = {
    "kinematic": "granflow_kinematic",
    "nonlinear": "granflow_nonlinear",
    "void": "granflow_void",
    "spot": "granflow_spot",
    "dem": "granflow_dem",
}


#: granflow's own hook implementations (the built-in metrics), registered first
#: under their name. Higher layers add theirs with :func:`register_core_plugin`
#: (the analysis package does on import), so this layer imports none of them.
_CORE_PLUGINS: dict[str, tuple[object, str]] = {}


def register_core_plugin(name: str, plugin: object, label: str) -> None:
    """Register one of granflow's own hook-implementing modules (``label`` names it in errors).

    Called at import time by the layers above the plugin host (the analysis
    package registers the built-in metrics); forgets the loaded plugins so
    the next registry lookup includes it.
    """
    if _CORE_PLUGINS.get(name, (None,))[0] is plugin:
        return
    _CORE_PLUGINS[name] = (plugin, label)
    refresh_models()


def _fail(message: str, exc: BaseException) -> None:
    if env_flag("GRANFLOW_STRICT_PLUGINS"):
        raise PluginError(f"{message}: {type(exc).__name__}: {exc}") from exc
    warnings.warn(f"{message}: {type(exc).__name__}: {exc}", GranflowPluginWarning, stacklevel=3)


def _dist_label(ep: importlib.metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "unknown distribution"
    return f"{dist.metadata['Name']} {dist.version}"


def _entry_points() -> list[importlib.metadata.EntryPoint]:
    return list(importlib.metadata.entry_points(group=PROJECT))


def build_plugin_manager(
    entry_points: Callable[[], list[importlib.metadata.EntryPoint]] | None = None,
) -> tuple[pluggy.PluginManager, dict[str, str]]:
    """A fresh manager with every plugin loaded, and ``{plugin name: provider label}``."""
    pm = pluggy.PluginManager(PROJECT)
    pm.add_hookspecs(hookspecs)
    providers: dict[str, str] = {}
    for name in env_list("GRANFLOW_BLOCK_PLUGINS"):
        pm.set_blocked(name)
    for name, (plugin, label) in _CORE_PLUGINS.items():
        pm.register(plugin, name=name)
        providers[name] = label
    if not env_flag("GRANFLOW_DISABLE_PLUGIN_AUTOLOAD"):
        for ep in (entry_points or _entry_points)():
            if pm.is_blocked(ep.name) or pm.get_plugin(ep.name) is not None:
                continue
            label = f"'{ep.name}' ({_dist_label(ep)})"
            try:
                plugin = ep.load()
                pm.register(plugin, name=ep.name)
            except Exception as exc:  # a broken plugin must not break granflow
                _fail(f"plugin {label} failed to load", exc)
                continue
            providers[ep.name] = label
    for name, module in BUILTIN_PLUGINS.items():
        if pm.is_blocked(name) or pm.get_plugin(name) is not None:
            continue
        try:
            plugin = importlib.import_module(module)
            pm.register(plugin, name=name)
        except Exception as exc:
            _fail(f"built-in plugin '{name}' ({module}) failed to load", exc)
            continue
        providers[name] = f"'{name}' (built-in {module})"
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        _fail("a plugin implements an unknown hook", exc)
    if env_flag("GRANFLOW_TRACE_PLUGINS"):
        pm.trace.root.setwriter(print)
        pm.enable_tracing()
    return pm, providers


def _run_hook(
    pm: pluggy.PluginManager, providers: dict[str, str], hook_name: str, registry: Any
) -> None:
    hook = getattr(pm.hook, hook_name)
    for impl in hook.get_hookimpls():  # registration order
        registry.current_provider = providers.get(impl.plugin_name, repr(impl.plugin_name))
        try:
            impl.function(registry=registry)
        except PluginConflictError:
            raise
        except Exception as exc:
            _fail(f"plugin {registry.current_provider} failed in {hook_name}", exc)
    registry.current_provider = "<unknown plugin>"


@functools.lru_cache(maxsize=1)
def _loaded() -> tuple[pluggy.PluginManager, dict[str, str]]:
    return build_plugin_manager()


def get_plugin_manager() -> pluggy.PluginManager:
    """The process-wide plugin manager (loaded once, see :func:`refresh_models`)."""
    return _loaded()[0]


@functools.lru_cache(maxsize=1)
def get_model_registry() -> ModelRegistry:
    """The registry of every model backend the installed plugins provide."""
    pm, providers = _loaded()
    registry = ModelRegistry()
    _run_hook(pm, providers, "granflow_register_models", registry)
    return registry


@functools.lru_cache(maxsize=1)
def get_metric_registry() -> MetricRegistry:
    """The registry of every metric (built-in and from plugins)."""
    pm, providers = _loaded()
    registry = MetricRegistry()
    _run_hook(pm, providers, "granflow_register_metrics", registry)
    return registry


def refresh_models() -> None:
    """Forget the loaded plugins; the next call discovers them again."""
    _loaded.cache_clear()
    get_model_registry.cache_clear()
    get_metric_registry.cache_clear()
