"""Third-party plugins: fake distributions in-process, and a real wheel install.

Part 1 puts fake installed distributions (a ``*.dist-info`` folder with an
``entry_points.txt`` of group ``granflow``, and the plugin module beside it)
on ``sys.path``, so :mod:`importlib.metadata` discovers them exactly as it
discovers installed plugins; nothing inside granflow is patched.

Part 2 builds wheels of granflow and of ``examples/third_party_plugin``,
installs them without network into a fresh venv that sees this
interpreter's dependencies through a ``.pth`` file, and checks discovery,
the wheel contents, the console script and a solve there.
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest

import granflow
from granflow.plugin.manager import (
    BUILTIN_PLUGINS,
    get_model_registry,
    get_plugin_manager,
    refresh_models,
)

ROOT = Path(__file__).resolve().parents[2]
TOY_DIR = ROOT / "examples" / "third_party_plugin"

#: A plugin module with a small valid backend (the point source, no walls).
GOOD_PLUGIN = '''
from __future__ import annotations

import granflow


class FakeToy(granflow.ModelBackend):
    name = "{model}"
    description = "a test backend from a fake distribution"
    observables = frozenset({{"velocity"}})
    geometries = frozenset({{"silo"}})
    parameters = (granflow.ParameterSpec(name="b", units="m", default=0.004, positive=True),)

    def solve(self, scene, /, *, b):
        import numpy as np

        x = np.linspace(-0.5 * scene.geometry.width, 0.5 * scene.geometry.width, 41)
        z = np.asarray(scene.heights or (0.05,))
        s = np.sqrt(4 * b * z)[:, None]
        v = scene.flow_rate / (np.sqrt(np.pi) * s) * np.exp(-(x[None, :] / s) ** 2)
        ds = granflow.field_dataset(x, z, v, -x[None, :] / (2 * z[:, None]) * v, scene=scene)
        ds.attrs["granflow_method"] = "fake"
        ds.attrs["granflow_error_estimate"] = 0.5
        return ds

    def estimate(self, scene, /, *, b):
        return granflow.Estimate(seconds=1e-3, error=0.5, method="fake")


@granflow.hookimpl
def granflow_register_models(registry):
    registry.add(FakeToy)
'''

BROKEN_IMPORT = "raise ImportError('the fake plugin needs libfrobnicate')\n"

BROKEN_HOOK = '''
import granflow


@granflow.hookimpl
def granflow_register_models(registry):
    registry.add(object)
'''


# ------------------------------------------------------------------ helpers
class FakeDists:
    """Create fake installed distributions in one folder on ``sys.path``."""

    def __init__(self, root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
        self.root = root
        self.modules: list[str] = []
        monkeypatch.syspath_prepend(str(root))

    def add(self, stem: str, version: str, source: str) -> str:
        """Distribution ``granflow-fake-<stem>`` whose entry point ``fake<stem>`` loads
        module ``granflow_fake_<stem>`` (written from ``source``); returns the entry name."""
        dist, entry, module = f"granflow-fake-{stem}", f"fake{stem}", f"granflow_fake_{stem}"
        info = self.root / f"{module}-{version}.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(
            f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n"
        )
        (info / "entry_points.txt").write_text(f"[granflow]\n{entry} = {module}\n")
        (self.root / f"{module}.py").write_text(textwrap.dedent(source))
        self.modules.append(module)
        importlib.invalidate_caches()
        return entry


@pytest.fixture
def fake_dists(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[FakeDists]:
    """Fake distributions for one test; plugins forgotten before and after."""
    refresh_models()
    (tmp_path / "site").mkdir()
    fakes = FakeDists(tmp_path / "site", monkeypatch)
    yield fakes
    for module in fakes.modules:
        sys.modules.pop(module, None)
    refresh_models()


@pytest.fixture
def tolerant(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GRANFLOW_STRICT_PLUGINS", "0")


@pytest.fixture
def strict(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GRANFLOW_STRICT_PLUGINS", "1")


# ------------------------------------------------- part 1: fake distributions
def test_fake_distribution_plugin_is_discovered_and_solves(fake_dists: FakeDists) -> None:
    assert "faketoy" not in granflow.models()
    fake_dists.add("toy", "1.2", GOOD_PLUGIN.format(model="faketoy"))
    assert "faketoy" not in granflow.models()  # the registry is cached until refreshed
    refresh_models()
    models = granflow.models()
    assert "faketoy" in models
    assert get_model_registry().provider("faketoy") == "'faketoy' (granflow-fake-toy 1.2)"
    scene = granflow.scenes.choi2005()
    ds = granflow.solve(scene, model="faketoy", b=0.005)
    assert ds.attrs["granflow_model"] == "faketoy"
    assert ds.attrs["granflow_method"] == "fake"
    assert json.loads(ds.attrs["granflow_params"]) == {"b": 0.005}
    with pytest.raises(granflow.ParameterError, match="'b'"):
        granflow.solve(scene, model="faketoy", b=-1.0)
    # the built-ins are still there: a plugin adds to them
    loaded = {name for name, _ in get_plugin_manager().list_name_plugin()}
    assert {"faketoy", *BUILTIN_PLUGINS} <= loaded


def test_fake_distribution_gone_after_refresh(fake_dists: FakeDists) -> None:
    fake_dists.add("toy", "1.2", GOOD_PLUGIN.format(model="faketoy"))
    refresh_models()
    assert "faketoy" in granflow.models()
    sys.path.remove(str(fake_dists.root))
    sys.modules.pop("granflow_fake_toy", None)
    refresh_models()
    assert "faketoy" not in granflow.models()
    sys.path.insert(0, str(fake_dists.root))  # monkeypatch restores sys.path itself


@pytest.mark.parametrize("source", [BROKEN_IMPORT, BROKEN_HOOK], ids=["import", "hook"])
def test_broken_plugin_warns_in_tolerant_mode(
    fake_dists: FakeDists, tolerant: None, source: str
) -> None:
    fake_dists.add("good", "1.0", GOOD_PLUGIN.format(model="fakegood"))
    fake_dists.add("broken", "0.3", source)
    refresh_models()
    with pytest.warns(granflow.GranflowPluginWarning) as record:
        models = granflow.models()
    messages = [str(w.message) for w in record]
    (message,) = [m for m in messages if "fakebroken" in m]
    assert "'fakebroken' (granflow-fake-broken 0.3)" in message
    if source is BROKEN_IMPORT:
        assert "ImportError: the fake plugin needs libfrobnicate" in message
    else:
        assert "not a granflow.ModelBackend subclass" in message
    # the others keep working
    assert "fakegood" in models
    granflow.solve(granflow.scenes.choi2005(), model="fakegood")


@pytest.mark.parametrize("source", [BROKEN_IMPORT, BROKEN_HOOK], ids=["import", "hook"])
def test_broken_plugin_raises_in_strict_mode(
    fake_dists: FakeDists, strict: None, source: str
) -> None:
    fake_dists.add("broken", "0.3", source)
    refresh_models()
    expected = r"'fakebroken' \(granflow-fake-broken 0\.3\)"
    with pytest.raises(granflow.PluginError, match=expected):
        granflow.models()


def test_two_plugins_one_model_name_conflict(fake_dists: FakeDists, strict: None) -> None:
    # strict mode only since issue 19: tolerant mode keeps the first (next test)
    fake_dists.add("a", "1.0", GOOD_PLUGIN.format(model="clash"))
    fake_dists.add("b", "2.0", GOOD_PLUGIN.format(model="clash"))
    refresh_models()
    with pytest.raises(granflow.PluginConflictError) as info:
        granflow.models()
    message = str(info.value)
    assert "'clash'" in message
    assert "'fakea' (granflow-fake-a 1.0)" in message
    assert "'fakeb' (granflow-fake-b 2.0)" in message


def test_two_plugins_one_model_name_keep_the_first_in_tolerant_mode(
    fake_dists: FakeDists, tolerant: None
) -> None:
    fake_dists.add("a", "1.0", GOOD_PLUGIN.format(model="clash"))
    fake_dists.add("b", "2.0", GOOD_PLUGIN.format(model="clash"))
    refresh_models()
    with pytest.warns(granflow.GranflowPluginWarning) as record:
        models = granflow.models()
    (message,) = [str(w.message) for w in record if "'clash'" in str(w.message)]
    assert "'fakea' (granflow-fake-a 1.0)" in message
    assert "'fakeb' (granflow-fake-b 2.0)" in message
    kept = get_model_registry().provider("clash")
    assert f"keeping the first, {kept}" in message
    assert "clash" in models and "kinematic" in models
    granflow.solve(granflow.scenes.choi2005(), model="clash")


# a third-party backend that takes the name of a built-in one
SHADOW_KINEMATIC = GOOD_PLUGIN.format(model="kinematic").replace(
    "@granflow.hookimpl", "@granflow.hookimpl(trylast=True)")

SHADOW_METRIC = """
import granflow


def flux(ds):
    raise AssertionError("the shadowing metric must not be used")


@granflow.hookimpl
def granflow_register_metrics(registry):
    registry.add("flux", flux, description="a shadow of the built-in flux")
"""


def test_a_plugin_shadowing_a_builtin_model_keeps_the_builtin_in_tolerant_mode(
    fake_dists: FakeDists, tolerant: None
) -> None:
    # issue 19, item 5: this used to make every solve fail with PluginConflictError
    fake_dists.add("shadow", "6.6", SHADOW_KINEMATIC)
    refresh_models()
    with pytest.warns(granflow.GranflowPluginWarning) as record:
        registry = get_model_registry()
    (message,) = [str(w.message) for w in record if "'kinematic'" in str(w.message)]
    builtin = registry.provider("kinematic")
    assert "granflow-fake-shadow" not in builtin and "granflow" in builtin
    assert f"keeping the first, {builtin}" in message
    assert "'fakeshadow' (granflow-fake-shadow 6.6)" in message
    ds = granflow.solve(granflow.scenes.choi2005(), model="kinematic")
    assert ds.attrs["granflow_method"] == "series"  # the built-in, not the fake point source


def test_a_plugin_shadowing_a_builtin_model_raises_in_strict_mode(
    fake_dists: FakeDists, strict: None
) -> None:
    fake_dists.add("shadow", "6.6", SHADOW_KINEMATIC)
    refresh_models()
    with pytest.raises(granflow.PluginConflictError,
                       match=r"model 'kinematic' is provided by two plugins: .*granflow.* and "
                             r"'fakeshadow' \(granflow-fake-shadow 6\.6\)"):
        granflow.models()


@pytest.mark.parametrize("mode", ["tolerant", "strict"])
def test_a_plugin_shadowing_a_builtin_metric(
    fake_dists: FakeDists, monkeypatch: pytest.MonkeyPatch, mode: str
) -> None:
    from granflow.plugin.manager import get_metric_registry

    monkeypatch.setenv("GRANFLOW_STRICT_PLUGINS", "1" if mode == "strict" else "0")
    fake_dists.add("metric", "0.1", SHADOW_METRIC)
    refresh_models()
    if mode == "strict":
        with pytest.raises(granflow.PluginConflictError,
                           match=r"metric 'flux' is provided by two plugins: .*core.* and "
                                 r"'fakemetric' \(granflow-fake-metric 0\.1\)"):
            get_metric_registry()
        return
    with pytest.warns(granflow.GranflowPluginWarning, match=r"metric 'flux' .* keeping the first"):
        registry = get_metric_registry()
    assert "core" in registry._providers["flux"]
    assert registry.get("flux").description != "a shadow of the built-in flux"


def _entry_named(fakes: FakeDists, entry: str, stem: str, source: str) -> None:
    """A distribution whose entry point is called ``entry`` (e.g. a built-in's name)."""
    fakes.add(stem, "1.0", source)
    info = fakes.root / f"granflow_fake_{stem}-1.0.dist-info" / "entry_points.txt"
    info.write_text(f"[granflow]\n{entry} = granflow_fake_{stem}\n")
    importlib.invalidate_caches()


@pytest.mark.parametrize("mode", ["tolerant", "strict"])
def test_a_plugin_taking_a_builtin_plugin_name(
    fake_dists: FakeDists, monkeypatch: pytest.MonkeyPatch, mode: str
) -> None:
    monkeypatch.setenv("GRANFLOW_STRICT_PLUGINS", "1" if mode == "strict" else "0")
    _entry_named(fake_dists, "kinematic", "impostor", GOOD_PLUGIN.format(model="impostor"))
    refresh_models()
    match = r"plugin name 'kinematic' is provided by two plugins: .* and 'kinematic' " \
            r"\(granflow-fake-impostor 1\.0\)"
    if mode == "strict":
        with pytest.raises(granflow.PluginConflictError, match=match):
            granflow.models()
        return
    with pytest.warns(granflow.GranflowPluginWarning, match=match):
        models = granflow.models()
    assert "impostor" not in models and "kinematic" in models
    assert "granflow_fake_impostor" not in sys.modules  # never imported


# ------------------------------------------- a plugin ending the host at import
EXITS = {
    "sys.exit(0)": "import sys\nsys.exit(0)\n",
    "sys.exit('bye')": "import sys\nsys.exit('bye')\n",
    "BaseException": "class Quit(BaseException):\n    pass\n\n\nraise Quit('own')\n",
    "GeneratorExit": "raise GeneratorExit('gen')\n",
}
EXIT_IN_HOOK = """
import sys

import granflow


@granflow.hookimpl
def granflow_register_models(registry):
    sys.exit(3)
"""


@pytest.mark.parametrize("source", [*EXITS.values(), EXIT_IN_HOOK],
                         ids=[*EXITS, "sys.exit in the hook"])
def test_a_plugin_exiting_at_import_warns_and_granflow_goes_on(
    fake_dists: FakeDists, tolerant: None, source: str
) -> None:
    # issue 19, item 3: SystemExit used to pass through the loader and end the host
    fake_dists.add("good", "1.0", GOOD_PLUGIN.format(model="fakegood"))
    fake_dists.add("exit", "0.1", source)
    refresh_models()
    with pytest.warns(granflow.GranflowPluginWarning) as record:
        models = granflow.models()
    (message,) = [str(w.message) for w in record if "fakeexit" in str(w.message)]
    assert "'fakeexit' (granflow-fake-exit 0.1) failed" in message
    kind = "SystemExit" if "exit" in source else source.rsplit("raise ", 1)[1].split("(")[0]
    assert f"{kind}: " in message
    assert {"fakegood", "kinematic"} <= set(models)
    granflow.solve(granflow.scenes.choi2005(), model="kinematic")


@pytest.mark.parametrize("source", [*EXITS.values(), EXIT_IN_HOOK],
                         ids=[*EXITS, "sys.exit in the hook"])
def test_a_plugin_exiting_at_import_is_a_plugin_error_in_strict_mode(
    fake_dists: FakeDists, strict: None, source: str
) -> None:
    fake_dists.add("exit", "0.1", source)
    refresh_models()
    with pytest.raises(granflow.PluginError,
                       match=r"'fakeexit' \(granflow-fake-exit 0\.1\) failed"):
        granflow.models()


@pytest.mark.parametrize("mode", ["tolerant", "strict"])
def test_ctrl_c_while_loading_a_plugin_still_stops(
    fake_dists: FakeDists, monkeypatch: pytest.MonkeyPatch, mode: str
) -> None:
    monkeypatch.setenv("GRANFLOW_STRICT_PLUGINS", "1" if mode == "strict" else "0")
    fake_dists.add("slow", "0.1", "raise KeyboardInterrupt\n")
    refresh_models()
    with pytest.raises(KeyboardInterrupt):
        granflow.models()


def test_a_plugin_exiting_at_import_does_not_end_the_cli(
    fake_dists: FakeDists, tmp_path: Path
) -> None:
    fake_dists.add("exit", "0.1", EXITS["sys.exit(0)"])
    env = {**os.environ, "GRANFLOW_STRICT_PLUGINS": "0",
           "PYTHONPATH": os.pathsep.join([str(fake_dists.root), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-m", "granflow", "models"], capture_output=True,
                          text=True, env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "kinematic" in proc.stdout  # the command did its work ...
    assert "fakeexit" in proc.stderr and "SystemExit" in proc.stderr  # ... and said why


def test_blocked_plugin_is_not_loaded(
    fake_dists: FakeDists, monkeypatch: pytest.MonkeyPatch
) -> None:
    fake_dists.add("broken", "0.3", BROKEN_IMPORT)
    monkeypatch.setenv("GRANFLOW_BLOCK_PLUGINS", "fakebroken")
    refresh_models()
    granflow.models()  # strict mode, yet no error: the broken plugin is blocked
    assert "granflow_fake_broken" not in sys.modules


# --------------------------------------------------------- part 2: a real install
def _run(cmd: list[str], cwd: Path, env: dict[str, str] | None = None) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        pytest.fail(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc.stdout


def _clean_env() -> dict[str, str]:
    skip = ("PYTHON", "PIP_", "VIRTUAL_ENV")
    env = {k: v for k, v in os.environ.items() if not k.startswith(skip)}
    env.update(PIP_DISABLE_PIP_VERSION_CHECK="1", PIP_NO_INPUT="1", PYTHONNOUSERSITE="1")
    env.setdefault("GRANFLOW_STRICT_PLUGINS", "1")
    return env


def _dependency_view(target: Path) -> Path:
    """A folder of links to this interpreter's site-packages, minus granflow itself.

    The new venv sees numpy, xarray, ... through it, but not the editable
    granflow install nor any granflow plugin, so what it finds is what the
    wheels installed.
    """
    target.mkdir()
    paths = sysconfig.get_paths()
    sources = dict.fromkeys([paths["purelib"], paths["platlib"]])
    for source in map(Path, sources):
        for entry in source.iterdir():
            low = entry.name.lower()
            if low.startswith(("granflow", "_granflow", "__editable__", "_editable_impl_")):
                continue
            if entry.suffix == ".pth" or (target / entry.name).exists():
                continue
            (target / entry.name).symlink_to(entry)
    return target


class Installed:
    """The fresh venv with the two wheels installed."""

    def __init__(self, root: Path, python: Path, bindir: Path, wheels: dict[str, Path]) -> None:
        self.root = root
        self.python = python
        self.bindir = bindir
        self.wheels = wheels

    def python_json(self, code: str) -> object:
        cmd = [str(self.python), "-c", textwrap.dedent(code)]
        out = _run(cmd, cwd=self.root, env=_clean_env())
        return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    root = tmp_path_factory.mktemp("real-install")
    wheel_dir = root / "wheels"
    env = _clean_env()
    pip = [sys.executable, "-m", "pip"]
    for project in (ROOT, TOY_DIR):
        _run(
            [*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
             "-w", str(wheel_dir), str(project)],
            cwd=root,
            env=env,
        )
    wheels = {p.name.split("-")[0]: p for p in wheel_dir.glob("*.whl")}
    assert set(wheels) == {"granflow", "granflow_toy"}, wheels
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=root, env=env)
    bindir = venv / ("Scripts" if os.name == "nt" else "bin")
    python = bindir / ("python.exe" if os.name == "nt" else "python")
    purelib = _run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        cwd=root,
        env=env,
    ).strip()
    deps = _dependency_view(root / "deps")
    (Path(purelib) / "granflow_test_deps.pth").write_text(f"{deps}\n")
    _run(
        [*pip, "--python", str(python), "install", "--no-deps", "--no-index", "-q",
         *map(str, wheels.values())],
        cwd=root,
        env=env,
    )
    return Installed(root, python, bindir, wheels)


def test_wheel_ships_builtin_plugins_as_top_level_packages(installed: Installed) -> None:
    with zipfile.ZipFile(installed.wheels["granflow"]) as whl:
        tops = {name.split("/")[0] for name in whl.namelist()}
        (entry_points,) = [
            n for n in whl.namelist() if n.endswith(".dist-info/entry_points.txt")
        ]
        table = whl.read(entry_points).decode()
    assert {"granflow", *BUILTIN_PLUGINS.values()} <= tops
    assert "plugins" not in tops
    for name, module in BUILTIN_PLUGINS.items():
        assert f"{name} = {module}" in table
    with zipfile.ZipFile(installed.wheels["granflow_toy"]) as whl:
        tops = {name.split("/")[0] for name in whl.namelist()}
    assert "granflow_toy" in tops


def test_installed_entry_points(installed: Installed) -> None:
    found = installed.python_json(
        """
        import importlib.metadata as md, json
        print(json.dumps({ep.name: [ep.value, ep.dist.metadata["Name"]]
                          for ep in md.entry_points(group="granflow")}))
        """
    )
    assert isinstance(found, dict)
    expected = {k: [v, "granflow"] for k, v in BUILTIN_PLUGINS.items()}
    expected["toy"] = ["granflow_toy", "granflow-toy"]
    assert found == expected


def test_installed_granflow_is_the_wheel(installed: Installed) -> None:
    where = installed.python_json(
        """
        import json, granflow, granflow_kinematic, granflow_toy
        print(json.dumps([granflow.__file__, list(granflow_kinematic.__path__)[0],
                          granflow_toy.__file__]))
        """
    )
    assert isinstance(where, list)
    for path in where:
        assert Path(path).resolve().is_relative_to((installed.root / "venv").resolve()), path


def test_installed_console_script_lists_toy(installed: Installed) -> None:
    script = installed.bindir / ("granflow.exe" if os.name == "nt" else "granflow")
    out = _run([str(script), "models"], cwd=installed.root, env=_clean_env())
    block = ("\n" + out).split("\ntoy: ")[1].split("\n\n")[0]
    assert "status:      available" in block
    assert "provider:    'toy' (granflow-toy 0.1.0)" in block
    (b_row,) = [line for line in block.splitlines() if line.strip().startswith("b ")]
    assert b_row.split()[:2] == ["b", "m"]
    assert "float > 0 m" in b_row


def test_installed_solve_with_toy(installed: Installed) -> None:
    result = installed.python_json(
        """
        import json, granflow
        scene = granflow.scenes.choi2005("silo", observables=("velocity", "stream_function"))
        ds = granflow.solve(scene, model="toy")
        print(json.dumps([ds.attrs["granflow_model"], ds.attrs["granflow_method"],
                          ds.attrs["granflow_error_estimate"], sorted(ds.data_vars),
                          float(ds["v"].integrate("x")[0]) / scene.flow_rate]))
        """
    )
    assert isinstance(result, list)
    model, method, error, variables, flux = result
    assert (model, method) == ("toy", "similarity")
    assert 0 < error < 1
    assert variables == ["psi", "u", "v"]
    assert flux == pytest.approx(1.0, rel=1e-3)


def test_installed_toy_passes_its_own_tests(installed: Installed) -> None:
    """The example's test suite (granflow's conformance suite) in the venv."""
    _run(
        [str(installed.python), "-m", "pytest", "-q", "-p", "no:cacheprovider",
         str(TOY_DIR / "tests")],
        cwd=installed.root,
        env=_clean_env(),
    )
