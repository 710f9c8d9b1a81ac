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
    section = text[text.index(f"## {DEM_SECTION}"):text.index(f"## {SECTIONS[8]}")]
    assert "**Steady state.**" in section and "claim of the paper" in section
    assert (tmp_path / "figures" / "dem_claims.png").exists()
    assert (tmp_path / "results" / "dem_flow_rate_vs_width.nc").exists()
    quantities = [r["quantity"] for r in res.summary]
    # one summary row per claim of the paper (#18: the rows carry the claims' verdicts)
    assert any(q.startswith("DEM: Beverloo exponent") for q in quantities)
    assert all(r["status"] == "measured" for r in res.summary if r["quantity"].startswith("DEM"))
    assert (res.dem["Q_W"] > 0).all()


def _tiny_dem(tmp_path):
    pytest.importorskip("lammps")
    if granflow.models()["dem"].unavailable_reason() is not None:
        pytest.skip(granflow.models()["dem"].unavailable_reason())
    res = StudyResult(outdir=tmp_path, config=TINY, seed=3)
    said: list[str] = []
    run_dem(res, 3, said.append)
    return res, said


def test_tiny_dem_section_measures_every_claim_and_writes_its_figure(tmp_path) -> None:
    """The smallest form of ``granflow study --dem`` (the CI's): every claim gets a verdict."""
    from granflow.workflows.study.dem import DEM_SETTINGS
    from granflow.workflows.study.dem_report import VERDICTS, claims, dem_section

    res, said = _tiny_dem(tmp_path)
    g = res.dem
    st = DEM_SETTINGS["tiny"]
    assert len(said) == 2 + len(st["widths"])  # silo, hopper, one line per orifice
    assert g["Q"] > 0 and g["Q_err"] > 0 and (g["Q_W"] > 0).all()
    # the steady-state diagnostics of every run, and the flux at every height
    assert set(g["steady"]) == {"silo", "hopper60", *(f"W{w:g}" for w in st["widths"])}
    assert g["flux_mean"].shape == g["flux_err"].shape == g["flux_z"].shape
    assert g["n_blocks"] == st["blocks"]
    # checked from the lowest analysed row to one cell under the window top, against
    # the grains leaving per second
    assert g["flux_z"].min() >= st["near"][0] * g["d"]
    assert g["flux_z"].max() <= st["top"] * g["d"] - 1.6 * g["d"] + 1e-12
    assert g["flux_ref"] == g["silo_attrs"]["dem_number_flux"]
    assert set(g["cpu_s"]) == set(g["steady"]) and all(v > 0 for v in g["cpu_s"].values())
    found = claims(g)
    assert len(found) == 6 and all(c.verdict in VERDICTS for c in found)
    text = dem_section(res)
    for c in found:
        assert f"**{c.verdict}**" in text
    assert (tmp_path / "figures" / "dem_claims.png").exists()
    rows = _dem_rows(res)
    assert [r["quantity"] for r in rows] == [f"DEM: {c.claim}" for c in found]
    assert all(r["status"] == "measured" for r in rows)


@pytest.mark.slow
def test_full_dem_section_runs_and_is_steady(tmp_path) -> None:
    """The full ``granflow study --dem`` (40 d silo; at most 20 minutes on 2 cores)."""
    pytest.importorskip("lammps")
    from granflow.workflows.study import FULL
    from granflow.workflows.study.dem_report import VERDICTS, claims, steady_heights

    res = StudyResult(outdir=tmp_path, config=FULL, seed=2005)
    run_dem(res, 2005, lambda s: None)
    g = res.dem
    assert g["L"] >= 40 * g["d"]
    assert all(v[2] == 1 and v[3] == 0 for v in g["steady"].values()), g["steady"]
    # the grains crossing every height per second against those leaving (#18: steady
    # at every height, the number flux, which needs no packing fraction)
    assert g["flux_kind"] == "number"
    chk = steady_heights(g["flux_mean"], g["flux_err"], g["flux_ref"], g["flux_ref_err"],
                         g["n_blocks"])
    assert chk["rows"] > 30 and chk["passed"], chk
    assert all(c.verdict in VERDICTS for c in claims(g))
