"""The planner: the cheapest registered backend that answers a scene at its tolerance.

Every capable, available backend is asked for its :class:`~granflow.model.Estimate`
(predicted cost in seconds and relative error); the cheapest whose error
meets ``scene.tol`` wins; if none can, the most accurate one is chosen and
the explanation says so. Parameters given to :func:`granflow.solve` without
a model restrict the candidates to backends that accept them all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from granflow.core.env import env_flag
from granflow.core.scene import Scene
from granflow.exceptions import GranflowError, ModelNotFoundError
from granflow.plugin.backend import Estimate
from granflow.plugin.catalog import backend_call, incapable, models

__all__ = ["Plan", "plan"]


@dataclass(frozen=True)
class Plan:
    """The planner's choice and the estimates behind it."""

    model: str
    estimate: Estimate
    candidates: dict[str, Estimate | str] = field(default_factory=dict)

    @property
    def explanation(self) -> str:
        """One paragraph: what was chosen, why, and what else was considered."""
        e = self.estimate
        lines = [
            f"chose {self.model!r} (method {e.method!r}): predicted {e.seconds:.3g} s, "
            f"error {e.error:.3g}" + (f"; {e.reason}" if e.reason else "")
        ]
        for name, other in sorted(self.candidates.items()):
            if name == self.model:
                continue
            if isinstance(other, str):
                lines.append(f"not {name!r}: {other}")
            else:
                lines.append(
                    f"not {name!r} (method {other.method!r}): predicted {other.seconds:.3g} s, "
                    f"error {other.error:.3g}"
                )
        return "; ".join(lines)


def plan(scene: Scene, **params: Any) -> Plan:
    """Choose a backend for ``scene``.

    Raises
    ------
    ModelNotFoundError
        If no installed backend can produce the scene's observables.
    """
    candidates: dict[str, Estimate | str] = {}
    for name, backend in models().items():
        why_not = incapable(backend, scene) or backend.unavailable_reason()
        if why_not is None:
            known = {p.name for p in backend.parameters}
            extra = set(params) - known
            if extra:
                why_not = f"it has no parameter(s) {', '.join(sorted(extra))}"
        if why_not is not None:
            candidates[name] = why_not
            continue
        try:
            checked = backend.check_params(params)
            est = backend_call(name, "estimate", backend.estimate, scene, **checked)
        except GranflowError as exc:
            candidates[name] = f"cannot estimate: {exc}"
            continue
        except Exception as exc:  # a plugin's bug must not stop the others
            if env_flag("GRANFLOW_STRICT_PLUGINS"):
                raise
            candidates[name] = f"estimate failed ({type(exc).__name__}: {exc})"
            continue
        candidates[name] = est
    estimates = {n: e for n, e in candidates.items() if isinstance(e, Estimate)}
    usable = {n: e for n, e in estimates.items() if math.isfinite(e.seconds)}
    if not usable:
        reasons = "; ".join(f"{n}: {r}" for n, r in sorted(candidates.items()))
        msg = f"no installed model can answer this scene ({reasons or 'no models registered'})"
        raise ModelNotFoundError(msg)
    meeting = {n: e for n, e in usable.items() if e.error <= scene.tol}
    if meeting:
        name = min(meeting, key=lambda n: (meeting[n].seconds, n))
    else:
        name = min(usable, key=lambda n: (usable[n].error, usable[n].seconds, n))
    return Plan(name, usable[name], candidates)
