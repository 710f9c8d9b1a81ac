"""The paper study (``granflow study``) and ``granflow bench``."""

from __future__ import annotations

import contextlib
import io
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import granflow
from granflow import cli
from granflow.workflows.study import (
    QUICK,
    SECTIONS,
    STATUS,
    TINY,
    StudyConfig,
    StudyResult,
    run_study,
)
from granflow.workflows.study.running import _StageLog

pytestmark = pytest.mark.skipif(
    not {"spot", "void", "kinematic"} <= set(granflow.models()),
    reason="the study needs the spot, void and kinematic backends",
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[StudyResult, str]:
    """One tiny study for the whole module (about 10-20 s), with its progress lines."""
    out = tmp_path_factory.mktemp("study")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        res = run_study(out, config=TINY, seed=7, progress=True)
    return res, err.getvalue()


def test_every_file_exists_and_granflow_archives_open(
    tiny: tuple[StudyResult, str],
) -> None:
    res = tiny[0]
    names = set(res.paths)
    for geom in ("silo_W16", "hopper30", "hopper45", "hopper60"):
        for suffix in ("field", "profiles", "prediction"):
            assert f"{geom}_{suffix}" in names
    for name in ("silo_W16_tracks", "void_silo_W16_tracks", "void_silo_W16_field",
                 "silo_W12_field", "silo_W20_field", "silo_W24_field", "report", "summary.csv",
                 "results/flow_rate_vs_width", "results/flow_rate_vs_angle",
                 "results/beverloo_fit_k1", "results/silo_W16_fit_b",
                 "results/silo_W16_diffusion", "results/silo_W16_peclet",
                 "results/void_silo_W16_peclet"):
        assert name in names, name
    for name, path in res.paths.items():
        assert path.is_file(), path
        assert path.stat().st_size < 50e6, (path, path.stat().st_size)
        if path.suffix != ".nc":
            continue
        if name.startswith("results/"):
            with xr.open_dataset(path) as ds:
                assert ds.attrs["Conventions"] == "CF-1.10"
        else:
            ds = granflow.open_dataset(path)
            assert ds.attrs["granflow_kind"] in ("field", "tracks")


@pytest.mark.skipif(sys.platform == "win32", reason="the figure processes are forked")
def test_figures_drawn_on_forked_processes_are_the_serial_ones(
    tiny: tuple[StudyResult, str], tmp_path: Path,
) -> None:
    """The forked figure processes draw what the serial path draws (same PNG sizes)."""
    from dataclasses import replace

    from granflow.workflows.study.figures import _start_figures

    res = tiny[0]
    serial = {k[len("figures/"):]: p for k, p in res.paths.items() if k.startswith("figures/")}
    forked = _start_figures(replace(res, outdir=tmp_path), workers=2).result()
    assert set(forked) == set(serial)
    for name, path in forked.items():
        assert path.parent == tmp_path / "figures"
        # same figure, drawn by another process: PNG encoding is deterministic
        assert path.read_bytes() == serial[name].read_bytes(), name


def test_fit_heights_are_the_papers(tiny: tuple[StudyResult, str]) -> None:
    res = tiny[0]
    fit = res.results["silo_W16_fit_b"]
    d = granflow.scenes.CHOI2005["grain_diameter"]
    assert fit["z"].values / d == pytest.approx([9.1, 29.1])
    pred = res.datasets["silo_W16_prediction"]
    assert pred["z"].values / d == pytest.approx([29.1])
    assert np.ravel(pred.attrs["granflow_fit_from_z"]) / d == pytest.approx([9.1])


def test_report_mentions_every_section_and_figure(tiny: tuple[StudyResult, str]) -> None:
    res = tiny[0]
    text = res.paths["report"].read_text()
    for title in SECTIONS:
        assert f"## {title}" in text
    pngs = [p for n, p in res.paths.items() if n.startswith("figures/")]
    expected = {"profiles_silo_W16", "profiles_hopper30", "profiles_hopper45",
                "profiles_hopper60", "flow_rate", "local_b", "variance", "msd"}
    assert {p.stem for p in pngs} == expected
    for p in pngs:
        assert p.is_file() and p.stat().st_size > 1000
        assert f"figures/{p.name}" in text
    for p in res.paths.values():  # the file list documents every archive
        if p.suffix == ".nc" and p.parent == res.outdir:
            assert f"`{p.name}`" in text
    assert "pipeline check" in text and "imposed" in text


def test_summary_has_paper_and_granflow_columns_and_statuses(
    tiny: tuple[StudyResult, str],
) -> None:
    res = tiny[0]
    rows = res.summary
    assert {"quantity", "paper", "granflow", "status"} <= set(rows[0])
    statuses = {r["status"] for r in rows}
    assert {STATUS["input"], STATUS["check"], STATUS["measured"]} <= statuses
    assert statuses <= set(STATUS.values())
    by_q = {r["quantity"]: r for r in rows}
    assert "1.3d at z1, 2.3d at z2" in by_q["best-fit b, silo W=16mm"]["paper"]
    assert by_q["flow rate vs orifice (silo)"]["status"] == STATUS["check"]
    assert by_q["grain"]["status"] == STATUS["input"]
    for r in rows:
        assert r["paper"] and r["granflow"]
    frame = res.summary_frame()
    assert list(frame.columns[:4]) == ["quantity", "paper", "granflow", "status"]
    csv = res.paths["summary.csv"].read_text()
    assert csv.startswith("quantity,paper,granflow,status")


def test_every_check_row_has_a_criterion_and_a_verdict(tiny: tuple[StudyResult, str]) -> None:
    res = tiny[0]
    checks = [r for r in res.summary if r["status"] == STATUS["check"]]
    assert len(checks) >= 5
    for r in checks:
        assert r["criterion"], r["quantity"]
        assert re.fullmatch(r"PASS|FAIL( \(\d+ of \d+\))?", r["verdict"]), r
    for r in res.summary:
        if r["status"] != STATUS["check"]:
            assert r["verdict"] == "" and r["criterion"] == ""
    assert res.checks and all(c.verdict in ("PASS", "FAIL") for c in res.checks)
    text = res.paths["report"].read_text()
    assert f"{len(res.checks) - len(res.failed_checks)} of {len(res.checks)} pipeline checks" \
        in text
    assert "| criterion | verdict |" in text.replace("| off by | allowed ", "")


def test_errors_are_never_printed_as_zero(tiny: tuple[StudyResult, str]) -> None:
    res = tiny[0]
    text = res.paths["report"].read_text() + res.paths["summary.csv"].read_text()
    assert not re.search(r"\+- 0\.0+(?![0-9])", text), re.search(r".{40}\+- 0\.0+.{10}", text)


def test_paper_column_has_z1_and_z2_where_the_paper_puts_them(
    tiny: tuple[StudyResult, str],
) -> None:
    by_q = {r["quantity"]: r for r in tiny[0].summary}
    assert by_q["best-fit b, hopper 60 deg"]["paper"] == \
        "2.6d (text: up to 2.8d) at z1, 3.2d (text: up to 4.5d) at z2"
    text = tiny[0].paths["report"].read_text()
    assert "| paper b(z1) |" in text and "| paper b(z2) |" in text
    assert "flow_rate='rows'" in text  # the flux each fit used is stated


def _with(res: StudyResult, **geometry_changes: dict) -> StudyResult:
    """A shallow copy of ``res`` whose geometries have some numbers replaced."""
    import copy

    out = copy.copy(res)
    out.geometries = {k: dict(v) for k, v in res.geometries.items()}
    for key, changes in geometry_changes.items():
        out.geometries[key].update(changes)
    return out


def test_findings_follow_the_numbers(tiny: tuple[StudyResult, str]) -> None:
    from granflow.workflows.study.summary import _findings

    res = tiny[0]
    d = 3e-3
    e = 0.01 * d
    rising = _with(res, hopper30={"b_z1": 2.0 * d, "b_z1_err": e},
                   hopper45={"b_z1": 2.4 * d, "b_z1_err": e},
                   hopper60={"b_z1": 2.8 * d, "b_z1_err": e})
    falling = _with(res, hopper30={"b_z1": 2.8 * d, "b_z1_err": e},
                    hopper45={"b_z1": 2.4 * d, "b_z1_err": e},
                    hopper60={"b_z1": 2.0 * d, "b_z1_err": e})
    assert "at z1 it rises" in _findings(rising)["b_angle"]
    assert "as in the paper" in _findings(rising)["b_angle"].split("at z2")[0]
    assert "at z1 it falls" in _findings(falling)["b_angle"]
    assert "unlike the paper (rises)" in _findings(falling)["b_angle"]
    up = _with(res, silo_W16={"b_z1": 1.3 * d, "b_z1_err": e, "b_z2": 2.3 * d, "b_z2_err": e})
    same = _with(res, silo_W16={"b_z1": 1.3 * d, "b_z1_err": e, "b_z2": 1.3 * d,
                                "b_z2_err": e})
    assert "silo_W16: b(z2) = 2.300d +- 0.010d is larger than b(z1)" in _findings(up)["b_height"]
    assert "is agrees" not in _findings(same)["b_height"]
    assert "agrees within errors with b(z1)" in _findings(same)["b_height"]


def test_check_verdicts_flip_with_the_numbers(tiny: tuple[StudyResult, str]) -> None:
    from granflow.workflows.study.summary import _summary

    res = tiny[0]
    d = 3e-3
    bev_free = res.results.get("beverloo_fit_k_free")
    bev_k1 = res.results["beverloo_fit_k1"]
    q18 = float(res.results["flow_rate_vs_angle"]["Q"].values[0])

    def row(r: StudyResult) -> dict[str, str]:
        rows = _summary(r, r.config, bev_free, bev_k1, q18)
        return next(x for x in rows if x["quantity"].startswith("b from the slope") and
                    x["quantity"].endswith("silo"))

    from granflow.workflows.study.spot_field import spot_b_expected

    expected, _ = spot_b_expected("var", 1.3, 2.5, 16.0 / 3.0)  # what the spot model gives
    good = _with(res, silo_W16={"b_var": expected * d, "b_var_err": 0.02 * d})
    bad = _with(res, silo_W16={"b_var": 1.60 * d, "b_var_err": 0.05 * d})
    assert row(good)["verdict"] == "PASS"
    assert row(bad)["verdict"] == "FAIL"
    assert "3 standard errors" in row(bad)["criterion"]
    assert any(c.name == "silo b from <x^2>_v" and not c.passed for c in bad.checks)


def test_progress_one_line_per_stage(tiny: tuple[StudyResult, str]) -> None:
    lines = tiny[1].strip().splitlines()
    assert len(lines) >= 10
    assert all(line.startswith("granflow study [") for line in lines)
    assert any("spot silo_W16" in line for line in lines)
    assert any("report:" in line for line in lines)


def _fake_solve(task, max_elements):  # noqa: ANN001, ANN202 - a pool worker's stand-in
    import time as _t

    _t.sleep(0.6 * task.cost)
    return {"key": task.key, "solve_s": 0.6 * task.cost, "solve_cpu_s": 0.0, "fit_s": 0.0,
            "diffusion_s": 0.0, "total_s": 0.6 * task.cost, "total_cpu_s": 0.0,
            "warnings": ["GranflowWarning: a warning from the worker"]}


def test_simulation_progress_moves_while_tasks_run(monkeypatch: pytest.MonkeyPatch) -> None:
    from dataclasses import replace as dc_replace

    from granflow.core.progress import Progress
    from granflow.workflows.study import running

    monkeypatch.setattr(running, "_solve_task", _fake_solve)  # the forked workers see it
    tasks = [running._Task(k, "silo", None, 0.0, "spot", {"runs": 1, "duration": 0.1,
                                                          "warmup": 0.0}, False, c)
             for k, c in (("a", 8.0), ("b", 4.0), ("c", 6.0))]
    seen: list[tuple[float, str]] = []
    bar = Progress("sims", sum(t.cost for t in tasks), enabled=False)
    bar.callback = lambda done, total: seen.append((done, bar.label))
    lines: list[str] = []
    cfg = dc_replace(TINY, workers=2)
    if "fork" not in __import__("multiprocessing").get_all_start_methods():
        pytest.skip("the stand-in solver reaches the workers only by fork")
    done = running._run_tasks(tasks, cfg, lines.append, bar)
    assert set(done) == {"a", "b", "c"}
    partial = [v for v, _ in seen if v not in (0.0, 4.0, 12.0, 18.0)]
    assert partial, seen  # estimated progress of running tasks between completions
    assert all(0 < v < 18 for v in partial)
    assert any("a, b running" in lab for _, lab in seen)
    assert any("a, c running" in lab for _, lab in seen)
    assert bar.label == "sims"  # restored
    assert sum("a warning from the worker" in m for m in lines) == 3
    assert lines[-1].startswith("simulations: ") and "2 worker processes" in lines[-1]


def test_progress_is_silent_when_disabled(capsys: pytest.CaptureFixture[str]) -> None:
    _StageLog(False)("a stage")
    assert capsys.readouterr().err == ""


def test_configs_are_ordered_by_cost() -> None:
    full = StudyConfig()
    assert QUICK.duration < full.duration and TINY.duration < QUICK.duration
    assert full.runs == 3
    assert set(full.flow_orifices) >= {0.012, 0.016, 0.020, 0.024}


def test_cli_run_has_quick_and_bench(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["run", "--help"]) == 0
    assert "--quick" in capsys.readouterr().out
    assert cli.main(["bench", "--help"]) == 0
    assert "--quick" in capsys.readouterr().out
    args = cli.build_parser().parse_args(["run", "--quick", "-o", "x"])
    assert args.quick and args.scene is None and args.func is cli.cmd_run


def test_cli_quick_with_a_scene_is_an_error(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    scene = tmp_path / "s.toml"
    granflow.scenes.choi2005().to_toml(scene)
    code = cli.main(["run", str(scene), "--quick", "-o", str(tmp_path / "o")])
    assert code == 1
    assert "--quick applies to the study" in capsys.readouterr().err


def test_bench_work_precision_sets_the_continuum_backends_side_by_side(tmp_path: Path) -> None:
    from granflow.workflows.bench import work_precision

    rows, fig = work_precision(tmp_path / "wp.png", tols=(1e-2,), repeats=1)
    assert fig is not None and fig.is_file() and fig.stat().st_size > 1000
    by = {r["backend"]: r for r in rows}
    assert {"kinematic (pde)", "nonlinear (pde)"} <= set(by)
    for r in by.values():  # each meets its tolerance against the exact series (slack 2)
        assert float(r["true error"]) <= 2 * float(r["tol"]), r


def test_bench_finds_the_benchmarks() -> None:
    from granflow.workflows.bench import _command, _scripts, benchmarks_dir

    names = [p.stem for p in _scripts(benchmarks_dir(), None)]
    assert names[0] == "kinematic"
    assert {"kinematic", "fitting", "tracks", "particles", "sweep"} <= set(names)
    cmd = _command(benchmarks_dir() / "kinematic.py", True, Path("figs"))
    assert "--quick" in cmd and "--out" in cmd
    with pytest.raises(granflow.GranflowError, match="no benchmark called"):
        _scripts(benchmarks_dir(), ["nosuch"])


@pytest.mark.slow
def test_bench_quick_one_benchmark(tmp_path: Path) -> None:
    from granflow.workflows.bench import run_bench

    res = run_bench(tmp_path, quick=True, only=["tracks"], progress=False)
    assert not res.failed, res.outputs
    assert "| tracks | ok |" in res.report.read_text()


@pytest.mark.slow
def test_granflow_run_quick_writes_the_report(tmp_path: Path) -> None:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    # its wall time is a benchmark's business (benchmarks/), not this test's
    proc = subprocess.run([sys.executable, "-m", "granflow.cli", "run", "--quick", "-o",
                           str(tmp_path)], capture_output=True, text=True, env=env,
                          timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "| quantity | paper | granflow | status |" in proc.stdout
    assert (tmp_path / "report.md").is_file()
    assert re.search(r"report: .*report\.md", proc.stderr)


@pytest.mark.slow
def test_granflow_run_quick_quiet_prints_nothing(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "granflow.cli", "run", "--quick", "--quiet",
                           "-o", str(tmp_path)], capture_output=True, text=True, timeout=300,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == ""
