"""``granflow.sweep``: grids, seeds, the store (resume, failures), TOML and the CLI.

The distributed tests share one ``LocalCluster`` of 2 single-thread worker
processes (created once for the module). Two test-only backends are defined
here: ``sweepnoise`` (stochastic, seeded) and ``sweepcrash`` (kills its
worker process the first time it runs). They reach the worker processes
through a ``WorkerPlugin`` pickled by value, so restarted workers get them too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
import xarray as xr

import granflow
from granflow import ModelBackend, ParameterError, ParameterSpec, SceneError
from granflow.cli import main
from granflow.plugin.manager import get_model_registry
from granflow.workflows.sweep import MANIFEST, SweepError, read_sweep_toml, sweep, task_seeds

distributed = pytest.importorskip("distributed")


# ------------------------------------------------------------ test backends
class Noise(ModelBackend):
    """Plug flow times (1 + eps N(0, 1)): a tiny seeded stochastic backend."""

    name: ClassVar[str] = "sweepnoise"
    observables = frozenset({"velocity"})
    stochastic: ClassVar[bool] = True
    parameters = (
        ParameterSpec(name="eps", units="1", default=0.01, bounds=(0.0, 1.0)),
        ParameterSpec(name="seed", type=int, units="1", default=None, bounds=(0, 2**63 - 1)),
    )

    def solve(self, scene, /, *, eps=0.01, seed=None):  # type: ignore[no-untyped-def]
        rng = np.random.default_rng(seed)
        g = scene.geometry
        x = np.linspace(-g.width / 2, g.width / 2, 7)
        z = np.asarray(scene.heights or (0.1,))
        v = scene.plug_speed * (1.0 + eps * rng.standard_normal((len(z), len(x))))
        ds = granflow.field_dataset(x, z, v, 0.0 * v, scene=scene)
        ds.attrs.update(granflow_method="noise", granflow_error_estimate=eps)
        return ds


class Crash(Noise):
    """Kills its worker process the first time (a marker file remembers it)."""

    name: ClassVar[str] = "sweepcrash"
    parameters = (ParameterSpec(name="marker", type=str, default=""),)

    def solve(self, scene, /, *, marker=""):  # type: ignore[no-untyped-def]
        if marker and not os.path.exists(marker):
            Path(marker).write_text("crashed once")
            os._exit(1)
        return super().solve(scene, eps=0.0, seed=0)


def _register_all() -> None:
    registry = get_model_registry()
    for cls in (Noise, Crash):
        if cls.name not in registry:
            registry.current_provider = "test (tests/workflows/test_sweep.py)"
            registry.add(cls)
            registry.current_provider = "<unknown plugin>"


class _Backends(distributed.WorkerPlugin):
    name = "granflow-test-sweep-backends"

    def setup(self, worker):  # type: ignore[no-untyped-def]
        _register_all()


@pytest.fixture(scope="module")
def client():  # type: ignore[no-untyped-def]
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    )
    c = distributed.Client(cluster)
    c.register_plugin(_Backends())
    yield c
    c.close()
    cluster.close()
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


@pytest.fixture
def backends():  # type: ignore[no-untyped-def]
    registry = get_model_registry()
    before = set(registry.names())
    _register_all()
    yield
    for name in set(registry.names()) - before:
        registry.remove(name)


@pytest.fixture
def silo() -> granflow.Scene:
    return granflow.scenes.choi2005()


def _manifest(store: Path) -> dict:
    return json.loads((store / MANIFEST).read_text())


def _point(base: granflow.Scene, orifice: float) -> granflow.Scene:
    geom = granflow.Silo(base.geometry.width, orifice, base.geometry.height,
                         depth=base.geometry.depth)
    return base.replace(geometry=geom)


GRID_B = [0.003, 0.004]
GRID_W = [0.012, 0.016]


# ------------------------------------------------------------ distributed
def test_distributed_equals_serial_bit_for_bit(client, silo, tmp_path):
    ds = sweep({"base": silo, "orifice": GRID_W}, "kinematic", params={"b": GRID_B},
               client=client, store=tmp_path, progress=False)
    with ds:
        assert tuple(ds["v"].dims) == ("orifice", "b", "run", "z", "x")
        assert ds.sizes["run"] == 1 and ds.attrs["granflow_sweep_solved"] == 4
        assert ds["orifice"].attrs["units"] == "m" and ds["b"].attrs["units"] == "m"
        for w in GRID_W:
            for b in GRID_B:
                ref = granflow.solve(_point(silo, w), model="kinematic", b=b)
                got = ds.sel(orifice=w, b=b, run=0).load()
                for name in ref.data_vars:
                    assert got[name].dtype == ref[name].dtype
                    assert np.array_equal(got[name].values, ref[name].values), name
                np.testing.assert_array_equal(got["x"], ref["x"])
    files = sorted(tmp_path.glob("task-*.nc"))
    assert len(files) == 4
    one = granflow.open_dataset(files[0])  # each file is a valid granflow archive
    assert one.attrs["granflow_model"] == "kinematic"


def test_resume_does_only_missing_tasks(client, silo, tmp_path):
    grid = {"base": silo, "orifice": GRID_W}
    sweep(grid, "kinematic", params={"b": GRID_B}, client=client, store=tmp_path).close()
    files = {t["file"]: t for t in _manifest(tmp_path)["tasks"]}
    deleted = sorted(files)[:2]
    for name in deleted:
        (tmp_path / name).unlink()
    kept = {name: (tmp_path / name).stat().st_mtime_ns for name in files if name not in deleted}
    ds = sweep(grid, "kinematic", params={"b": GRID_B}, client=client, store=tmp_path)
    ds.close()
    assert (ds.attrs["granflow_sweep_solved"], ds.attrs["granflow_sweep_skipped"]) == (2, 2)
    solves = {t["file"]: t["solves"] for t in _manifest(tmp_path)["tasks"]}
    assert solves == {name: 2 if name in deleted else 1 for name in files}
    assert {n: (tmp_path / n).stat().st_mtime_ns for n in kept} == kept


def test_failing_task_leaves_the_others(client, silo, tmp_path):
    params = {"method": ["series", "erf"], "b": GRID_B}  # 'erf' cannot meet tol here
    with pytest.raises(SweepError) as info:
        sweep(silo, "kinematic", params=params, client=client, store=tmp_path)
    err = info.value
    assert len(err.failures) == 2 and err.solved == 2
    assert {f["coords"]["method"] for f in err.failures} == {"erf"}
    # the kinematic backend's error was called ToleranceError before 0.2
    assert all(f["error_type"] in {"ParameterError", "ToleranceError", "KinematicToleranceError"}
               for f in err.failures)
    assert all("cannot meet tol" in f["error"] for f in err.failures)
    assert all(f["scene"]["geometry"]["kind"] == "silo" for f in err.failures)
    assert "method='erf'" in str(err) and "cannot meet tol" in str(err)
    tasks = _manifest(tmp_path)["tasks"]
    assert sorted(t["status"] for t in tasks) == ["done", "done", "failed", "failed"]
    for t in tasks:
        assert (tmp_path / t["file"]).exists() == (t["status"] == "done")
    # the successful ones are reused: a sweep of only 'series' solves nothing
    ds = sweep(silo, "kinematic", params={"method": ["series"], "b": GRID_B},
               client=client, store=tmp_path)
    with ds:
        assert ds.attrs["granflow_sweep_solved"] == 0 and ds.attrs["granflow_sweep_skipped"] == 2


def test_seeded_results_do_not_depend_on_scheduling(client, backends, silo, tmp_path):
    kw = {"params": {"eps": [0.01, 0.1]}, "runs": 3, "seed": 7}
    far = sweep(silo, "sweepnoise", client=client, store=tmp_path / "a", **kw).load()
    here = sweep(silo, "sweepnoise", scheduler="sync", store=tmp_path / "b", **kw).load()
    threads = sweep(silo, "sweepnoise", scheduler="threads", workers=2,
                    store=tmp_path / "c", **kw).load()
    xr.testing.assert_identical(far.drop_attrs(), here.drop_attrs())
    xr.testing.assert_identical(far.drop_attrs(), threads.drop_attrs())
    assert far["seed"].dims == ("eps", "run")
    assert far["seed"].values.ravel().tolist() == task_seeds(7, 6)
    # each task's seed is the one granflow.solve gets: compare with a direct solve
    direct = granflow.solve(silo, model="sweepnoise", eps=0.1, seed=int(far["seed"][1, 2]))
    assert np.array_equal(far["v"].sel(eps=0.1, run=2).values, direct["v"].values)
    other = sweep(silo, "sweepnoise", scheduler="sync", store=tmp_path / "d",
                  **{**kw, "seed": 8}).load()
    assert not np.array_equal(other["v"].values, far["v"].values)


def test_killed_worker_is_retried(client, backends, silo, tmp_path):
    marker = tmp_path / "crashed"
    ds = sweep(silo, "sweepcrash", params={"marker": str(marker)}, client=client,
               store=tmp_path / "store", retries=2)
    with ds:
        assert marker.exists() and ds.attrs["granflow_sweep_solved"] == 1
        assert ds.sizes["run"] == 1


# ------------------------------------------------------------ local scheduler
def test_damaged_or_foreign_file_is_recomputed(silo, tmp_path):
    params = {"b": GRID_B}
    sweep(silo, "kinematic", params=params, scheduler="sync", store=tmp_path).close()
    first, second = (tmp_path / t["file"] for t in _manifest(tmp_path)["tasks"])
    first.write_bytes(first.read_bytes()[:200])  # truncated
    second.write_bytes(b"")  # emptied
    ds = sweep(silo, "kinematic", params=params, scheduler="threads", store=tmp_path)
    ds.close()
    assert ds.attrs["granflow_sweep_solved"] == 2
    assert all("recomputed" in t["replaced"] for t in _manifest(tmp_path)["tasks"])
    # a valid file of another task under this task's name is detected too
    a, b = (tmp_path / t["file"] for t in _manifest(tmp_path)["tasks"])
    b.write_bytes(a.read_bytes())
    ds = sweep(silo, "kinematic", params=params, scheduler="threads", store=tmp_path)
    ds.close()
    assert (ds.attrs["granflow_sweep_solved"], ds.attrs["granflow_sweep_skipped"]) == (1, 1)
    ref = granflow.solve(silo, model="kinematic", b=GRID_B[1])
    with sweep(silo, "kinematic", params=params, scheduler="sync", store=tmp_path) as again:
        assert np.array_equal(again["v"].sel(b=GRID_B[1], run=0).values, ref["v"].values)


def test_list_of_scenes_and_progress(silo, tmp_path):
    scenes = [granflow.scenes.choi2005(orifice=w) for w in GRID_W]  # flow rate follows W
    seen: list[tuple[int, int]] = []
    def record(done: int, total: int) -> None:
        seen.append((done, total))

    with sweep(scenes, "kinematic", store=tmp_path, progress=record) as ds:
        assert ds.sizes["scene"] == 2
        assert ds["orifice"].dims == ("scene",)
        np.testing.assert_array_equal(ds["orifice"], GRID_W)
        assert ds["flow_rate"].values[0] < ds["flow_rate"].values[1]
        ref = granflow.solve(scenes[1], model="kinematic")
        assert np.array_equal(ds["v"].isel(scene=1, run=0).values, ref["v"].values)
    assert seen == [(1, 2), (2, 2)]


def test_hopper_grid_over_two_fields(tmp_path):
    base = granflow.scenes.choi2005("hopper", angle=45)
    grid = {"base": base, "orifice": [0.018, 0.02], "angle": [45, 60]}
    with sweep(grid, "kinematic", params={"b": 0.004}, store=tmp_path) as ds:
        assert dict(ds["v"].sizes) == {"orifice": 2, "angle": 2, "run": 1, "z": 2,
                                       "x": ds.sizes["x"]}
        assert ds["angle"].attrs["units"] == "degree"
        # the hopper's walls differ with the angle
        assert not np.array_equal(ds["x_left"].sel(angle=45).values,
                                  ds["x_left"].sel(angle=60).values)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"scenes": {"base": None}}, SceneError, "needs 'base'"),
        ({"scenes": {"bogus": [1]}}, SceneError, "unknown scene grid key 'bogus'"),
        ({"scenes": {"orifice": [0.012, 0.5]}}, SceneError, r"orifice=0\.5.*orifice must be <="),
        ({"scenes": {"angle": [30]}}, SceneError, r"unknown silo field.*angle"),
        ({"scenes": {"orifice": [0.012, 0.012]}}, SweepError, "repeated values"),
        ({"scenes": {"orifice": []}}, SweepError, "no values"),
        ({"params": {"bee": [1]}}, ParameterError, "unknown parameter.*'bee'"),
        ({"params": {"b": [0.004, -1.0]}}, ParameterError, r"task 1 \(b=-1\.0.*> 0"),
        ({"runs": 2}, SweepError, "deterministic.*runs=2"),
        ({"runs": 0}, SweepError, "runs must be"),
        ({"seed": -1}, SweepError, "seed must be"),
        ({"model": "nosuch"}, granflow.ModelNotFoundError, "no model called 'nosuch'"),
        ({"scheduler": "gpu"}, SweepError, "scheduler must be one of"),
    ],
)
def test_definition_errors_before_anything_runs(silo, tmp_path, kwargs, error, match):
    args = {"scenes": silo, "model": "kinematic", "store": tmp_path / "s"}
    if isinstance(kwargs.get("scenes"), dict) and "base" not in kwargs["scenes"]:
        kwargs = {**kwargs, "scenes": {"base": silo, **kwargs["scenes"]}}
    args.update(kwargs)
    with pytest.raises(error, match=match):
        sweep(args.pop("scenes"), args.pop("model"), **args)
    assert not (tmp_path / "s").exists()


def test_seed_in_params_is_rejected(backends, silo, tmp_path):
    with pytest.raises(SweepError, match="do not give it in params"):
        sweep(silo, "sweepnoise", params={"seed": 3}, store=tmp_path)


def test_import_granflow_does_not_import_dask():
    code = ("import sys, granflow, granflow.workflows.sweep; "
            "assert 'dask' not in sys.modules, 'dask'")
    subprocess.run([sys.executable, "-c", code], check=True)


# ------------------------------------------------------------ TOML and CLI
SWEEP_TOML = """\
model = "kinematic"
store = "out"
seed = 3

grain_diameter = 0.003
flow_rate = 0.0047
heights = [0.0273, 0.0873]

[geometry]
kind = "silo"
width = 0.2
orifice = 0.016
height = 0.9

[params]
b = [0.003, 0.004]
method = "series"

[sweep]
orifice = [0.012, 0.016]
"""


def test_read_sweep_toml(tmp_path):
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP_TOML)
    kw = read_sweep_toml(path)
    assert kw["model"] == "kinematic" and kw["seed"] == 3 and kw["store"] == tmp_path / "out"
    assert kw["params"] == {"b": [0.003, 0.004], "method": "series"}
    assert kw["scenes"]["orifice"] == [0.012, 0.016]
    assert kw["scenes"]["base"].flow_rate == 0.0047


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (("seed = 3", "seed = 3\nsed = 4"), r"line 4: unknown key 'sed'"),
        (("[sweep]\n", "[sweep]\nbogus = [1]\n"), r"unknown key 'bogus' in \[sweep\]"),
        (("orifice = [0.012, 0.016]", "orifice = 0.012"), "must be a list"),
        (('model = "kinematic"\n', ""), "missing required key 'model'"),
        (("flow_rate = 0.0047", "flow_rate = -1"), r"line 6 \(flow_rate\)"),
        (("[params]", "[parms]"), "unknown key 'parms'"),
    ],
)
def test_sweep_toml_errors_name_the_key(tmp_path, edit, match):
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP_TOML.replace(*edit))
    with pytest.raises((SweepError, SceneError), match=match):
        read_sweep_toml(path)


@pytest.mark.usefixtures("watchdog")
def test_sweep_toml_is_read_as_utf8_text_from_a_regular_file(tmp_path):
    path = tmp_path / "sweep.toml"
    path.write_bytes(b"\xef\xbb\xbf" + SWEEP_TOML.encode())  # a UTF-8 byte-order mark
    assert read_sweep_toml(path)["model"] == "kinematic"
    path.write_bytes(SWEEP_TOML.encode().replace(b"kinematic", b"kin\xe9matic"))
    with pytest.raises(SweepError, match=r"sweep.toml: not UTF-8 text \(byte \d+\)"):
        read_sweep_toml(path)
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    with pytest.raises(SweepError, match="fifo.toml"):  # refused at once, never blocks
        read_sweep_toml(fifo)


def test_cli_sweep_runs_and_resumes(tmp_path, capsys):
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP_TOML)
    assert main(["sweep", str(path)]) == 0
    out = capsys.readouterr()
    assert "4 (4 solved, 0 already in the store)" in out.out
    assert "dims:" in out.out and "orifice=2" in out.out
    assert out.err == ""  # not a terminal: no progress counter
    assert main(["sweep", str(path), "--scheduler", "sync"]) == 0
    assert "0 solved, 4 already in the store" in capsys.readouterr().out
    assert main(["sweep", str(path), "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    assert len(list((tmp_path / "out").glob("task-*.nc"))) == 4


def test_cli_sweep_reports_failures_in_one_line(tmp_path, capsys):
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP_TOML.replace('method = "series"', 'method = ["series", "erf"]'))
    assert main(["sweep", str(path), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("granflow: error: 4 of 8 sweep tasks failed")
    assert "method='erf'" in err


def test_open_task_gives_one_point_with_its_provenance(silo, tmp_path):
    from granflow.workflows.sweep import open_task

    grid = {"base": silo, "orifice": GRID_W}
    sweep(grid, "kinematic", params={"b": GRID_B}, scheduler="sync", store=tmp_path).close()
    one = open_task(tmp_path, orifice=0.012, b=0.004)
    granflow.validate(one)
    assert one.attrs["scene_orifice"] == 0.012
    assert json.loads(one.attrs["granflow_params"])["b"] == 0.004
    with pytest.raises(SweepError, match="0 tasks.*match"):
        open_task(tmp_path, orifice=0.013, b=0.004)
    with pytest.raises(SweepError, match="dimensions"):
        open_task(tmp_path, orifice=0.012)


def test_interrupted_sweep_resumes(silo, tmp_path):
    def interrupt(done: int, total: int) -> None:
        if done == 2:
            raise KeyboardInterrupt

    b = [0.003, 0.0035, 0.004, 0.0045]
    with pytest.raises(KeyboardInterrupt):
        sweep(silo, "kinematic", params={"b": b}, scheduler="sync", store=tmp_path,
              progress=interrupt)
    statuses = [t["status"] for t in _manifest(tmp_path)["tasks"]]
    assert sorted(statuses) == ["done", "done", "pending", "pending"]
    assert len(list(tmp_path.glob("task-*.nc"))) == 2
    with sweep(silo, "kinematic", params={"b": b}, scheduler="sync", store=tmp_path) as ds:
        assert (ds.attrs["granflow_sweep_solved"], ds.attrs["granflow_sweep_skipped"]) == (2, 2)
    assert [t["solves"] for t in _manifest(tmp_path)["tasks"]] == [1, 1, 1, 1]


@pytest.mark.parametrize("scheduler", ["processes", "distributed"])
def test_local_process_schedulers(silo, tmp_path, scheduler):
    with sweep(silo, "kinematic", params={"b": GRID_B}, scheduler=scheduler, workers=2,
               store=tmp_path) as ds:
        ref = granflow.solve(silo, model="kinematic", b=GRID_B[0])
        assert np.array_equal(ds["v"].sel(b=GRID_B[0], run=0).values, ref["v"].values)
        assert ds.attrs["granflow_sweep_solved"] == 2
