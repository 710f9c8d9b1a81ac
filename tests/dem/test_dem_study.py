"""``granflow study --dem``: the opt-in DEM section of the study and its report."""

from __future__ import annotations

import importlib.util

import pytest

import granflow
from granflow import cli
from granflow.workflows.study import DEM_SECTION, SECTIONS, TINY, StudyResult, run_dem
from granflow.workflows.study.dem import _dem_rows


@pytest.fixture
def no_lammps(monkeypatch: pytest.MonkeyPatch) -> None:
    real = importlib.util.find_spec

    def find_spec(name: str, *args, **kwargs):  # type: ignore[no-untyped-def]
        return None if name == "lammps" else real(name, *args, **kwargs)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)


def test_cli_run_has_a_dem_flag(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["run", "--help"]) == 0
    assert "--dem" in capsys.readouterr().out
    args = cli.build_parser().parse_args(["run", "--dem", "--quick", "-o", "x"])
    assert args.dem and args.quick and args.func is cli.cmd_run
    assert not cli.build_parser().parse_args(["run"]).dem


def test_dem_with_a_scene_is_an_error(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    scene = granflow.scenes.choi2005().to_toml(tmp_path / "s.toml")
    code = cli.main(["run", str(scene), "--dem", "-o", str(tmp_path / "o")])
    assert code == 1
    assert "--dem applies to the study" in capsys.readouterr().err


def test_dem_section_is_skipped_with_a_reason_without_lammps(no_lammps, tmp_path) -> None:
    res = StudyResult(outdir=tmp_path, config=TINY, seed=1)
    said: list[str] = []
    run_dem(res, 1, said.append)
    assert "pip install granflow[dem]" in res.dem["skipped"]
    assert any("DEM section skipped" in s for s in said)
    (row,) = _dem_rows(res)
    assert row["status"] == "not applicable" and "skipped" in row["granflow"]


@pytest.mark.slow
def test_tiny_study_with_dem_writes_the_dem_section(tmp_path) -> None:
    pytest.importorskip("lammps")
    from granflow.workflows.study import run_study

    res = run_study(tmp_path, config=TINY, seed=3, progress=False, dem=True)
    assert "skipped" not in res.dem
    text = res.paths["report"].read_text()
    assert f"## {DEM_SECTION}" in text
    # the DEM section comes before the files section
    assert text.index(f"## {DEM_SECTION}") < text.index(f"## {SECTIONS[8]}")
    assert "Where each model fails" in text
    assert (tmp_path / "figures" / "dem.png").exists()
    assert (tmp_path / "results" / "dem_flow_rate_vs_width.nc").exists()
    quantities = [r["quantity"] for r in res.summary]
    assert any(q.startswith("DEM flow rate vs orifice") for q in quantities)
    assert all(r["status"] == "measured" for r in res.summary if r["quantity"].startswith("DEM"))
    assert (res.dem["Q_W"] > 0).all()
