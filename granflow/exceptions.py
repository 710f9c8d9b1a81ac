"""The granflow exception and warning family.

Every error a user can trigger is a :class:`GranflowError`. Where the fault
is a value (a scene field, a dataset variable, a model parameter) the class
also derives from :class:`ValueError`, so ``except ValueError`` keeps working.
Messages name the field at fault, the value given and what is allowed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = [
    "ConvergenceError",
    "FitError",
    "GranflowError",
    "GranflowPluginWarning",
    "GranflowWarning",
    "MetricNotFoundError",
    "ModelNotFoundError",
    "ParameterError",
    "PluginConflictError",
    "PluginError",
    "SceneError",
    "SchemaError",
    "SweepError",
    "ToleranceError",
]


class GranflowError(Exception):
    """Base class of every error raised by granflow."""


class SchemaError(GranflowError, ValueError):
    """A dataset does not follow the granflow data model."""


class SceneError(GranflowError, ValueError):
    """A scene or geometry field has a value outside its allowed range."""


class ParameterError(GranflowError, ValueError):
    """A model parameter is unknown, of the wrong type or out of bounds."""


class ToleranceError(GranflowError, ValueError):
    """A solver cannot reach the requested tolerance within its resolution cap."""


class ModelNotFoundError(GranflowError, KeyError):
    """No registered backend has the requested name or can serve the scene."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class MetricNotFoundError(GranflowError, KeyError):
    """No registered metric has the requested name."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class SweepError(GranflowError):
    """Some tasks of a sweep failed; the others' results are in the store.

    Attributes
    ----------
    failures : list of dict
        One entry per failed task: ``index``, ``coords``, ``scene``,
        ``params``, ``error_type``, ``error`` and ``traceback``.
    store : pathlib.Path or None
        The store holding the successful results.
    solved, skipped : int
        Tasks solved in this call, and tasks found complete in the store.
    """

    def __init__(self, message: str, failures: list[dict[str, Any]] | None = None,
                 store: Path | None = None, solved: int = 0, skipped: int = 0) -> None:
        super().__init__(message)
        self.failures = failures or []
        self.store = store
        self.solved = solved
        self.skipped = skipped


class PluginError(GranflowError):
    """A plugin failed to load or registered an invalid backend."""


class PluginConflictError(PluginError):
    """Two plugins register a backend under the same name."""


class FitError(GranflowError, RuntimeError):
    """A model could not be fitted to data."""


class ConvergenceError(FitError):
    """An iterative method did not converge."""


class GranflowWarning(UserWarning):
    """Base class of every warning emitted by granflow."""


class GranflowPluginWarning(GranflowWarning):
    """A plugin failed to load; the others keep working."""
