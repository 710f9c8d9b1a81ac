"""Shared fixtures: strict plugin loading, a fresh registry, paper scenes."""

from __future__ import annotations

import os
import signal

os.environ.setdefault("GRANFLOW_STRICT_PLUGINS", "1")

import numpy as np
import pytest
from hypothesis import settings

# The default run is reproducible: hypothesis draws the same examples every
# time. HYPOTHESIS_PROFILE=explore draws new ones (to hunt for edge cases).
settings.register_profile("default", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

#: the bad-input catalogue's shared fixtures (tests/bad_input_helpers.py)
pytest_plugins = ["bad_input_helpers"]

import granflow  # noqa: E402 - once the env flag and the hypothesis profile are set
from granflow.plugin.manager import get_model_registry, refresh_models  # noqa: E402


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


#: seconds the ``watchdog`` fixture allows one test
WATCHDOG_S = 20


class Hang(Exception):  # noqa: N818 - a test signal, not a granflow error
    """Raised by the watchdog when a call does not return in time."""


@pytest.fixture
def watchdog():
    """Fail (rather than hang) a test running longer than ``WATCHDOG_S`` (the bad-input tests)."""

    def fire(signum, frame):  # type: ignore[no-untyped-def]
        raise Hang(f"no answer within {WATCHDOG_S} s (hang)")

    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(WATCHDOG_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
