"""Test helpers for granflow and for plugin authors.

Submodules are imported explicitly so that ``import granflow.testing`` stays
light and needs no test-only dependency:

``granflow.testing.conformance``
    the shared conformance suite for model backends.
``granflow.testing.strategies``
    hypothesis strategies for valid scenes, field and tracks datasets
    (requires ``hypothesis``).
"""

from __future__ import annotations

__all__: list[str] = []
