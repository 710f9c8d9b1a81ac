"""The examples in public docstrings and in the user guide run (doctest).

* every ``>>>`` example in the docstrings of granflow's public modules;
* every ``pycon`` code block of the user guide (``docs/user-guide/*.md``) and
  of the front page, each page one doctest whose blocks share a namespace, in order;
* every public name of the documented namespaces has an entry in the API
  reference (``docs/api/*.rst``), so a new public name cannot go undocumented.
"""

from __future__ import annotations

import doctest
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GUIDE = sorted(p for p in (ROOT / "docs" / "user-guide").glob("*.md") if p.stem != "index")
#: Pages whose code runs here: every user-guide page with a ``pycon`` block, and the front
#: page. (study.md shows ``examples/paper_silo.py``, run by tests/test_examples.py.)
PAGES = [ROOT / "docs" / "index.md"] + [p for p in GUIDE if "```pycon" in p.read_text("utf-8")]

#: Modules whose docstrings are collected (public names and the private modules that
#: define some of them: a doctest is collected from the module that defines its object).
MODULES = [
    "granflow",
    "granflow.accessor",
    "granflow.core.closures",
    "granflow.core.env",
    "granflow.core.geometry",
    "granflow.core.io",
    "granflow.core.presets",
    "granflow.core.provenance",
    "granflow.core.scene",
    "granflow.core.schema",
    "granflow.core.units",
    "granflow.plugin.backend",
    "granflow.plugin.catalog",
    "granflow.plugin.hookspecs",
    "granflow.plugin.registry",
    "granflow.plugin.solve",
    "granflow.numerics",
    "granflow.numerics.checks",
    "granflow.numerics.grid",
    "granflow.numerics.packing",
    "granflow.numerics.particles",
    "granflow.numerics.walls",
    "granflow.numerics.continuum",
    "granflow.analysis._fits",
    "granflow.analysis._flow",
    "granflow.analysis._profiles",
    "granflow.analysis.compare",
    "granflow.analysis.fitting",
    "granflow.analysis.ingest",
    "granflow.analysis.linking",
    "granflow.analysis.metrics",
    "granflow.analysis.readers",
    "granflow.analysis.tracks",
    "granflow.testing.conformance",
    "granflow.testing.strategies",
    "granflow.viz.fields",
    "granflow.viz.tracks",
    "granflow.workflows.sweep",
]

#: Namespaces whose ``__all__`` must each appear in the API reference.
DOCUMENTED = {
    "granflow": "granflow",
    "granflow.scenes": "granflow.scenes",
    "granflow.closures": "granflow.closures",
    "granflow.metrics": "granflow.metrics",
    "granflow.tracks": "granflow.tracks",
    "granflow.linking": "granflow.linking",
    "granflow.ingest": "granflow.ingest",
    "granflow.plots": "granflow.plots",
    "granflow.plots_tracks": "granflow.plots_tracks",
    "granflow.numerics": "granflow.numerics",
    "granflow.numerics.grid": "granflow.numerics.grid",
    "granflow.numerics.checks": "granflow.numerics.checks",
    "granflow.numerics.packing": "granflow.numerics.packing",
    "granflow.numerics.particles": "granflow.numerics.particles",
    "granflow.numerics.walls": "granflow.numerics.walls",
    "granflow.numerics.continuum": "granflow.numerics.continuum",
    "granflow.testing.conformance": "granflow.testing.conformance",
    "granflow.testing.strategies": "granflow.testing.strategies",
}

FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _run(test: doctest.DocTest) -> None:
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    runner.run(test, out=lambda _s: None)  # failures are re-run verbosely below
    if runner.failures:
        report: list[str] = []
        doctest.DocTestRunner(optionflags=FLAGS).run(test, out=report.append)
        pytest.fail("".join(report), pytrace=False)


def _docstring_tests() -> list[doctest.DocTest]:
    finder = doctest.DocTestFinder(exclude_empty=True)
    tests: list[doctest.DocTest] = []
    for name in MODULES:
        module = importlib.import_module(name)
        for test in finder.find(module, name):
            if test.examples and test.name.startswith(name):
                tests.append(test)
    return sorted(tests, key=lambda t: t.name)


DOCSTRING_TESTS = _docstring_tests()


@pytest.mark.parametrize("test", DOCSTRING_TESTS, ids=[t.name for t in DOCSTRING_TESTS])
def test_docstring_examples(test: doctest.DocTest, tmp_path: Path,
                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    globs = dict(test.globs)
    test.globs = globs
    try:
        _run(test)
    finally:
        test.globs.clear()


_FENCE = re.compile(r"^```pycon[^\n]*\n(.*?)^```", re.S | re.M)


def _guide_test(page: Path) -> doctest.DocTest:
    """The page's pycon blocks as one doctest; other lines blanked (line numbers kept)."""
    text = page.read_text(encoding="utf-8")
    keep = [False] * len(text.splitlines())
    for m in _FENCE.finditer(text):
        first = text.count("\n", 0, m.start(1))
        for i in range(first, first + m.group(1).count("\n")):
            keep[i] = True
    source = "\n".join(line if k else "" for line, k in zip(text.splitlines(), keep))
    return doctest.DocTestParser().get_doctest(source, {"__name__": "__main__"},
                                               page.stem, str(page), 0)


@pytest.mark.parametrize("page", PAGES, ids=[p.stem for p in PAGES])
def test_user_guide_page(page: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # the pages run from the repository root (they write only into temporary folders)
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr("sys.path", list(__import__("sys").path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    test = _guide_test(page)
    assert test.examples, f"{page.name}: no pycon example found"
    try:
        _run(test)
    finally:
        test.globs.clear()
        import matplotlib.pyplot as plt

        plt.close("all")


def _documented_names() -> set[str]:
    names: set[str] = set()
    for rst in (ROOT / "docs" / "api").glob("*.rst"):
        current = "granflow"
        for line in rst.read_text(encoding="utf-8").splitlines():
            m = re.match(r"\.\. (?:currentmodule|module|automodule):: (\S+)", line)
            d = re.match(r"\.\. (?:data|function|class):: (\w+)", line)
            if m:
                current = m.group(1)
                names.add(current)
            elif d:
                names.add(f"{current}.{d.group(1)}")
            elif re.match(r"^   [A-Za-z_][\w.]*$", line) and not line.strip().startswith(":"):
                names.add(f"{current}.{line.strip()}")
    return names


def _object(dotted: str) -> object:
    """The object a dotted name documents (attributes first: no deprecated alias imported)."""
    parts = dotted.split(".")
    obj: object = importlib.import_module(parts[0])
    for i, part in enumerate(parts[1:], start=2):
        if hasattr(obj, part):
            obj = getattr(obj, part)
            continue
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            return None
    return obj


@pytest.mark.parametrize("namespace", sorted(DOCUMENTED))
def test_every_public_name_has_a_page(namespace: str) -> None:
    """Each name is documented under this namespace or, for a re-export, as the same object."""
    module = importlib.import_module(namespace)
    documented = _documented_names()
    same = {id(_object(n)) for n in documented if n.startswith("granflow")}
    missing = []
    for name in module.__all__:
        obj = getattr(module, name)
        if name == "__version__" or f"{namespace}.{name}" in documented:
            continue
        if (callable(obj) or isinstance(obj, type)) and id(obj) in same:
            continue
        missing.append(name)
    assert not missing, f"{namespace}: no API page for {missing} (add them to docs/api/*.rst)"


def test_accessor_methods_have_pages() -> None:
    from granflow.accessor import GranflowAccessor

    documented = _documented_names()
    public = [n for n in vars(GranflowAccessor) if not n.startswith("_")]
    missing = [n for n in public if f"xarray.Dataset.granflow.{n}" not in documented]
    assert not missing, f"ds.granflow: no API page for {missing} (docs/api/accessor.rst)"


def test_guide_pages_are_in_the_toctree() -> None:
    index = (ROOT / "docs" / "user-guide" / "index.md").read_text(encoding="utf-8")
    missing = [p.stem for p in GUIDE if p.stem != "index" and p.stem not in index]
    assert not missing, f"user-guide pages outside the toctree: {missing}"

