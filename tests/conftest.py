"""Shared fixtures: strict plugin loading, a fresh registry, paper scenes."""

from __future__ import annotations

import os

os.environ.setdefault("GRANFLOW_STRICT_PLUGINS", "1")

import numpy as np
import pytest
from hypothesis import settings

# The default run is reproducible: hypothesis draws the same examples every
# time. HYPOTHESIS_PROFILE=explore draws new ones (to hunt for edge cases).
settings.register_profile("default", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

import granflow
from granflow.plugin.manager import get_model_registry, refresh_models


@pytest.fixture
def silo_scene() -> granflow.Scene:
    """The paper's silo (W = 16 mm) at z1 = 9.1 d and z2 = 29.1 d."""
    return granflow.scenes.choi2005("silo")


@pytest.fixture
def hopper_scene() -> granflow.Scene:
    """The paper's 45 degree hopper (W = 18 mm)."""
    return granflow.scenes.choi2005("hopper", angle=45)


@pytest.fixture
def register_backend():
    """Register backend classes for one test; restore the registry afterwards."""
    added: list[str] = []
    registry = get_model_registry()

    def add(cls):  # type: ignore[no-untyped-def]
        registry.current_provider = f"test ({cls.__module__})"
        registry.add(cls)
        registry.current_provider = "<unknown plugin>"
        added.append(cls.name)
        return cls

    yield add
    for name in added:
        registry.remove(name)


@pytest.fixture
def fresh_plugins():
    """Forget loaded plugins before and after the test."""
    refresh_models()
    yield
    refresh_models()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20051)
