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

The built-ins load first (their entry points, else the fallback), then the
third-party entry points, so a name two plugins claim keeps the built-in one.

A plugin's import or hook never ends the host: ``SystemExit`` (a plugin that
calls ``sys.exit``) and any other ``BaseException`` count as a load failure,
except ``KeyboardInterrupt``, which propagates (a real Ctrl-C stops granflow).

``GRANFLOW_STRICT_PLUGINS=1`` turns every load failure into a
:class:`PluginError` (a duplicate plugin, model or metric name into a
:class:`PluginConflictError`); tolerant mode warns
(:class:`GranflowPluginWarning`), keeps the first-registered one and goes
on. ``GRANFLOW_BLOCK_PLUGINS=a,b`` blocks plugins by name.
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


def _guarded(message: str, call: Callable[[], Any]) -> tuple[bool, Any]:
    """``(True, call())``, or ``(False, None)`` after :func:`_fail` if the plugin failed.

    Catches every ``BaseException`` but ``KeyboardInterrupt``: a plugin that
    calls ``sys.exit()`` (``SystemExit``) or raises ``GeneratorExit`` or its
    own ``BaseException`` while loading must not end the host, but a real
    Ctrl-C must still stop it.
    """
    try:
        return True, call()
    except KeyboardInterrupt:
        raise
    except PluginConflictError:
        raise
    except BaseException as exc:  # noqa: BLE001 - a broken plugin must not break granflow
        _fail(message, exc)
        return False, None


def _is_builtin(ep: importlib.metadata.EntryPoint) -> bool:
    """An entry point of one of granflow's own backends (name and module as shipped)."""
    return BUILTIN_PLUGINS.get(ep.name) == ep.value


def _duplicate(pm: pluggy.PluginManager, providers: dict[str, str],
               ep: importlib.metadata.EntryPoint, label: str) -> None:
    """A second plugin under a name already loaded: skip it (the first stays)."""
    old = pm.get_plugin(ep.name)
    if getattr(old, "__name__", None) == ep.value.partition(":")[0]:
        return  # the same module seen twice (e.g. two copies of one distribution on sys.path)
    msg = (f"plugin name {ep.name!r} is provided by two plugins: {providers.get(ep.name, '?')} "
           f"and {label}; keeping the first (uninstall one, or block one with "
           "GRANFLOW_BLOCK_PLUGINS)")
    if env_flag("GRANFLOW_STRICT_PLUGINS"):
        raise PluginConflictError(msg)
    warnings.warn(msg, GranflowPluginWarning, stacklevel=3)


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
    eps = [] if env_flag("GRANFLOW_DISABLE_PLUGIN_AUTOLOAD") else list(
        (entry_points or _entry_points)())
    builtin = [ep for ep in eps if _is_builtin(ep)]
    for ep in builtin:  # granflow's own first: they keep the names they have always had
        _load_entry_point(pm, providers, ep)
    for name, module in BUILTIN_PLUGINS.items():
        if pm.is_blocked(name) or pm.get_plugin(name) is not None:
            continue
        _register(pm, providers, name, functools.partial(importlib.import_module, module),
                  f"'{name}' (built-in {module})", f"built-in plugin '{name}' ({module})")
    for ep in eps:
        if not _is_builtin(ep):
            _load_entry_point(pm, providers, ep)
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        _fail("a plugin implements an unknown hook", exc)
    if env_flag("GRANFLOW_TRACE_PLUGINS"):
        pm.trace.root.setwriter(print)
        pm.enable_tracing()
    return pm, providers


def _load_entry_point(pm: pluggy.PluginManager, providers: dict[str, str],
                      ep: importlib.metadata.EntryPoint) -> None:
    """Import and register one entry point (a failure warns or, strict, raises)."""
    if pm.is_blocked(ep.name):
        return
    label = f"'{ep.name}' ({_dist_label(ep)})"
    if pm.get_plugin(ep.name) is not None:
        _duplicate(pm, providers, ep, label)
        return
    _register(pm, providers, ep.name, ep.load, label, f"plugin {label}")


def _register(pm: pluggy.PluginManager, providers: dict[str, str], name: str,
              load: Callable[[], Any], label: str, who: str) -> None:
    """Load a plugin module and register it as ``name``, guarded (see :func:`_guarded`)."""
    ok, plugin = _guarded(f"{who} failed to load", load)
    if ok and _guarded(f"{who} failed to load", functools.partial(pm.register, plugin,
                                                                   name=name))[0]:
        providers[name] = label


def _run_hook(
    pm: pluggy.PluginManager, providers: dict[str, str], hook_name: str, registry: Any
) -> None:
    hook = getattr(pm.hook, hook_name)
    rank = {name: i for i, name in enumerate(providers)}  # registration order: ours first
    impls = sorted(hook.get_hookimpls(), key=lambda impl: rank.get(impl.plugin_name, len(rank)))
    for impl in impls:  # (not pluggy's call order, which tryfirst/trylast would change)
        registry.current_provider = providers.get(impl.plugin_name, repr(impl.plugin_name))
        try:
            _guarded(f"plugin {registry.current_provider} failed in {hook_name}",
                     functools.partial(impl.function, registry=registry))
        finally:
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
