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


def test_progress_one_line_per_stage(tiny: tuple[StudyResult, str]) -> None:
    lines = tiny[1].strip().splitlines()
    assert len(lines) >= 10
    assert all(line.startswith("granflow study [") for line in lines)
    assert any("spot silo_W16" in line for line in lines)
    assert any("report:" in line for line in lines)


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
