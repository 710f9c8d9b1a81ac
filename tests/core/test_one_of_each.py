"""The helpers written once: environment flags, the history line, the progress reporter."""

from __future__ import annotations

import io
import json
import re
import threading

import numpy as np
import pytest

from granflow._version import __version__
from granflow.core.env import env_flag, env_list
from granflow.core.progress import Progress, format_seconds
from granflow.core.provenance import append_history, history_line, to_json

STAMP = r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ"


# ------------------------------------------------------------------ env flags
@pytest.mark.parametrize("value", ["1", "true", "TRUE", " yes ", "On"])
def test_true_flags(monkeypatch: pytest.MonkeyPatch, value: str) -> None:
    monkeypatch.setenv("GRANFLOW_TEST_FLAG", value)
    assert env_flag("GRANFLOW_TEST_FLAG")


@pytest.mark.parametrize("value", ["", "0", "false", "no", "off", "2", "enabled"])
def test_false_flags(monkeypatch: pytest.MonkeyPatch, value: str) -> None:
    monkeypatch.setenv("GRANFLOW_TEST_FLAG", value)
    assert not env_flag("GRANFLOW_TEST_FLAG")


def test_unset_flag_and_lists(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GRANFLOW_TEST_FLAG", raising=False)
    assert not env_flag("GRANFLOW_TEST_FLAG")
    monkeypatch.setenv("GRANFLOW_TEST_LIST", " a, ,b ,")
    assert env_list("GRANFLOW_TEST_LIST") == ["a", "b"]


def test_the_plugin_manager_and_planner_read_flags_through_env_flag() -> None:
    """One parser: no module of the package reads a GRANFLOW_* flag itself."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "granflow"
    offenders = []
    for path in root.rglob("*.py"):
        if path.name == "env.py":
            continue
        text = path.read_text()
        if re.search(r"environ(\.get)?\(?\[?\s*[\"']GRANFLOW_", text):
            offenders.append(str(path.relative_to(root)))
    assert not offenders


# ------------------------------------------------------------------ history
def test_history_line_names_the_version_and_the_call() -> None:
    line = history_line("solve(model='kinematic')")
    assert re.fullmatch(rf"{STAMP} granflow {re.escape(__version__)}: solve\(model='kinematic'\)",
                        line)


@pytest.mark.parametrize("old", [None, "", "  ", "made by hand\n"])
def test_append_history_keeps_what_was_there(old: str | None) -> None:
    attrs = {} if old is None else {"history": old}
    text = append_history(attrs, "fit_b()")
    lines = text.splitlines()
    if old and old.strip():
        assert lines[0] == old.strip() and len(lines) == 2
    else:
        assert len(lines) == 1
    assert lines[-1].endswith("fit_b()")
    assert "history" not in attrs or attrs["history"] == old  # not modified in place


def test_to_json_is_netcdf_safe() -> None:
    text = to_json({"b": np.float64(1.5e-3), "n": np.arange(2), "inf": float("inf"),
                    "f": len})
    back = json.loads(text)
    assert back["b"] == 1.5e-3 and back["n"] == [0, 1] and back["inf"] == "inf"
    assert back["f"]["reproducible"] is False


# ------------------------------------------------------------------ progress
class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_terminal_rewrites_one_line() -> None:
    out = _Tty()
    p = Progress("spot silo", 2.0, unit="s simulated", stream=out, interval=0.0)
    assert p.enabled and p.live
    p.update(0.5)
    p.update(1.0)
    p.close()
    text = out.getvalue()
    assert text.count("\r") == 3 and text.endswith("\n") and text.count("\n") == 1
    assert "spot silo:  50.0% (1 of 2 s simulated)" in text
    assert "elapsed, about" in text and "left" in text


def test_progress_in_a_log_writes_plain_lines_when_asked() -> None:
    out = io.StringIO()
    quiet = Progress("fits", 3, stream=out)
    quiet.update(1)
    quiet.close()
    assert out.getvalue() == ""  # not a terminal, not asked: a library stays quiet
    p = Progress("fits", 3, unit="fits", stream=out, plain=True, plain_interval=0.0)
    for k in range(1, 4):
        p.update(k)
    p.close("done")
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert lines[0].startswith("fits:  33.3% (1 of 3 fits)")
    assert lines[-1] == "fits: done"


def test_progress_disabled_still_calls_back() -> None:
    seen: list[tuple[float, float]] = []
    out = _Tty()
    p = Progress("sweep", 4, enabled=False, callback=lambda d, t: seen.append((d, t)),
                 stream=out)
    p.advance()
    p.advance(2)
    p.close()
    assert seen == [(1.0, 4.0), (3.0, 4.0)] and out.getvalue() == ""


def test_progress_sums_parallel_parts() -> None:
    p = Progress("runs", 40.0, enabled=False)
    threads = [threading.Thread(target=lambda k=k: [p.update_part(k, i + 1.0)
                                                      for i in range(10)])
               for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert p.done == 40.0


def test_remaining_is_linear_and_unknown_before_progress() -> None:
    p = Progress("x", 10.0, enabled=False)
    assert p.remaining() == float("inf")
    p.update(5.0)
    assert 0.0 <= p.remaining() <= p.elapsed * 1.0 + 1e-9


@pytest.mark.parametrize(("seconds", "text"), [(3.21, "3.2 s"), (65, "1 min 05 s"),
                                               (3720, "1 h 02 min"), (float("nan"), "?")])
def test_format_seconds(seconds: float, text: str) -> None:
    assert format_seconds(seconds) == text
