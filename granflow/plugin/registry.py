"""Registries of model backends and metrics, filled by the plugin hooks.

:class:`ModelRegistry` validates every backend as it is added, so a mistake
is reported against the plugin that made it.

A name registered twice (two plugins providing a model ``kinematic``, or a
metric ``rms``): in tolerant mode the first-registered one stays (the plugin
manager registers granflow's own first) and a :class:`GranflowPluginWarning`
names both providers; with ``GRANFLOW_STRICT_PLUGINS=1`` it is a
:class:`PluginConflictError`.
"""

from __future__ import annotations

import inspect
import re
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from granflow.core.env import env_flag
from granflow.core.scene import OBSERVABLES
from granflow.exceptions import (
    GranflowPluginWarning,
    MetricNotFoundError,
    ModelNotFoundError,
    PluginConflictError,
    PluginError,
)
from granflow.plugin.backend import ModelBackend, ParameterSpec

__all__ = ["MetricRegistry", "MetricSpec", "ModelRegistry"]

_SLUG = re.compile(r"^[a-z][a-z0-9_]*$")
_RESERVED = frozenset({"auto", "default", "all", "none"})
_GEOMETRIES = frozenset({"silo", "hopper"})


def _conflict(kind: str, name: str, first: str, second: str) -> None:
    """Two providers for one name: strict raises, tolerant warns and keeps ``first``."""
    msg = f"{kind} {name!r} is provided by two plugins: {first} and {second}"
    if env_flag("GRANFLOW_STRICT_PLUGINS"):
        raise PluginConflictError(
            f"{msg}; uninstall one, or block one with GRANFLOW_BLOCK_PLUGINS")
    warnings.warn(f"{msg}; keeping the first, {first} (uninstall or block the other with "
                  "GRANFLOW_BLOCK_PLUGINS)", GranflowPluginWarning, stacklevel=4)


class ModelRegistry:
    """Model backends by name, each with the plugin that provided it."""

    def __init__(self) -> None:
        self._classes: dict[str, type[ModelBackend]] = {}
        self._providers: dict[str, str] = {}
        self._instances: dict[str, ModelBackend] = {}
        #: Set by the plugin manager while a plugin's hook runs.
        self.current_provider: str = "<unknown plugin>"

    def add(self, backend: type[ModelBackend], *, replace: bool = False) -> None:
        """Validate and register a backend class.

        A second class under a registered name (``replace=False``) is ignored
        with a :class:`GranflowPluginWarning` naming both providers: the
        first-registered backend stays.

        Raises
        ------
        PluginError
            If the class breaks the backend contract (the message names it).
        PluginConflictError
            With ``GRANFLOW_STRICT_PLUGINS=1``, if another plugin already
            registered the same name.
        """
        provider = self.current_provider
        _check_backend(backend, provider)
        name = backend.name
        if name in self._classes and not replace and self._classes[name] is not backend:
            _conflict("model", name, self._providers[name], provider)
            return
        self._classes[name] = backend
        self._providers[name] = provider
        self._instances.pop(name, None)

    def remove(self, name: str) -> None:
        """Remove a backend (used by tests)."""
        self._classes.pop(name, None)
        self._providers.pop(name, None)
        self._instances.pop(name, None)

    def get(self, name: str) -> ModelBackend:
        """The backend instance called ``name`` (created on first use)."""
        if name not in self._classes:
            msg = (
                f"no model called {name!r}; "
                f"registered: {', '.join(sorted(self._classes)) or '(none)'}"
                " (a third-party model needs its plugin installed)"
            )
            raise ModelNotFoundError(msg)
        if name not in self._instances:
            self._instances[name] = self._classes[name]()
        return self._instances[name]

    def provider(self, name: str) -> str:
        """The plugin (and distribution) that registered ``name``."""
        return self._providers[name]

    def names(self) -> list[str]:
        """Registered model names, sorted."""
        return sorted(self._classes)

    def __contains__(self, name: object) -> bool:
        return name in self._classes

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self._classes)


def _check_backend(backend: Any, provider: str) -> None:
    where = f"plugin {provider}"
    if not (isinstance(backend, type) and issubclass(backend, ModelBackend)):
        msg = f"{where} registered {backend!r}, which is not a granflow.ModelBackend subclass"
        raise PluginError(msg)
    if inspect.isabstract(backend):
        msg = f"{where}: backend {backend.__name__} does not implement solve()"
        raise PluginError(msg)
    name = getattr(backend, "name", None)
    if not isinstance(name, str) or not _SLUG.match(name) or name in _RESERVED:
        msg = (
            f"{where}: backend {backend.__name__} has invalid name {name!r}; it must be a "
            f"lowercase slug (letters, digits, '_') and not one of {sorted(_RESERVED)}"
        )
        raise PluginError(msg)
    obs = set(backend.observables)
    if not obs or not obs <= set(OBSERVABLES):
        msg = (
            f"{where}: backend {name!r} observables {sorted(obs)} "
            f"must be a non-empty subset of {OBSERVABLES}"
        )
        raise PluginError(msg)
    geoms = set(backend.geometries)
    if not geoms or not geoms <= _GEOMETRIES:
        msg = (
            f"{where}: backend {name!r} geometries {sorted(geoms)} "
            f"must be a non-empty subset of {sorted(_GEOMETRIES)}"
        )
        raise PluginError(msg)
    for spec in backend.parameters:
        if not isinstance(spec, ParameterSpec):
            msg = (
                f"{where}: backend {name!r} parameters must be granflow.ParameterSpec, "
                f"got {spec!r}"
            )
            raise PluginError(msg)
    names = [p.name for p in backend.parameters]
    if len(set(names)) != len(names):
        msg = f"{where}: backend {name!r} declares a parameter twice: {names}"
        raise PluginError(msg)
    sig = inspect.signature(backend.solve)
    params = list(sig.parameters.values())[1:]  # drop self
    if not params or params[0].kind is not inspect.Parameter.POSITIONAL_ONLY:
        msg = (
            f"{where}: {name!r}.solve must take the scene as its first, positional-only "
            "argument: solve(self, scene, /, *, ...)"
        )
        raise PluginError(msg)
    keywords = []
    for p in params[1:]:
        if p.kind in (inspect.Parameter.VAR_KEYWORD, inspect.Parameter.VAR_POSITIONAL):
            msg = (
                f"{where}: {name!r}.solve must list its parameters explicitly, "
                f"not *{p.name}/**{p.name}"
            )
            raise PluginError(msg)
        if p.kind is not inspect.Parameter.KEYWORD_ONLY:
            msg = f"{where}: {name!r}.solve parameter {p.name!r} must be keyword-only (after '*')"
            raise PluginError(msg)
        keywords.append(p.name)
    if set(keywords) != set(names):
        msg = (
            f"{where}: {name!r}.solve keywords {sorted(keywords)} must equal its declared "
            f"parameters {sorted(names)}"
        )
        raise PluginError(msg)


@dataclass(frozen=True)
class MetricSpec:
    """A registered comparison metric."""

    name: str
    func: Callable[..., Any]
    description: str = ""
    kinds: tuple[str, ...] = ("field",)


class MetricRegistry:
    """Metrics by name, registered through ``granflow_register_metrics``."""

    def __init__(self) -> None:
        self._specs: dict[str, MetricSpec] = {}
        self._providers: dict[str, str] = {}
        self.current_provider: str = "<unknown plugin>"

    def add(
        self,
        name: str,
        func: Callable[..., Any],
        *,
        description: str = "",
        kinds: tuple[str, ...] = ("field",),
    ) -> None:
        """Register ``func`` as the metric ``name``.

        A second function under a registered name is ignored with a
        :class:`GranflowPluginWarning` naming both providers (the first stays);
        with ``GRANFLOW_STRICT_PLUGINS=1`` it raises :class:`PluginConflictError`.
        """
        if not isinstance(name, str) or not _SLUG.match(name):
            msg = f"plugin {self.current_provider}: metric name {name!r} must be a lowercase slug"
            raise PluginError(msg)
        if not callable(func):
            msg = f"plugin {self.current_provider}: metric {name!r} must be callable, got {func!r}"
            raise PluginError(msg)
        if name in self._specs and self._specs[name].func is not func:
            _conflict("metric", name, self._providers[name], self.current_provider)
            return
        self._specs[name] = MetricSpec(name, func, description, kinds)
        self._providers[name] = self.current_provider

    def get(self, name: str) -> MetricSpec:
        """The metric called ``name``."""
        if name not in self._specs:
            msg = (
                f"no metric called {name!r}; "
                f"registered: {', '.join(sorted(self._specs)) or '(none)'}"
            )
            raise MetricNotFoundError(msg)
        return self._specs[name]

    def names(self) -> list[str]:
        """Registered metric names, sorted."""
        return sorted(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._specs
