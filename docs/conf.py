"""Sphinx configuration of the granflow documentation.

Build (warnings are errors, nitpicky cross-references)::

    python -m sphinx -W -n --keep-going -b html docs docs/_build/html
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE / "_ext"))
sys.path.insert(0, str(ROOT / "examples" / "third_party_plugin" / "src"))

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# Sphinx sets the locale from the environment; under LANG=C.UTF-8 Python's
# locale.getlocale() then names a locale that cannot be set back, and cf-units (imported
# by granflow's unit conversions) fails at import while restoring LC_NUMERIC. Numbers
# are formatted in the C locale anyway.
import locale  # noqa: E402

locale.setlocale(locale.LC_NUMERIC, "C")

import cf_units  # noqa: E402, F401  (imported once, here, in the C locale)
import sphinx_autosummary_accessors  # noqa: E402

import granflow  # noqa: E402

project = "granflow"
author = "granflow developers"
copyright = "2026, granflow developers"  # noqa: A001
release = granflow.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.intersphinx",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
    "sphinx_autosummary_accessors",
    "matplotlib.sphinxext.plot_directive",
    "granflow_docs",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "**.ipynb_checkpoints", "gallery/*.ipynb", "gallery/*.py",
                    "gallery/*.zip", "gallery/*.json"]
templates_path = ["_templates", sphinx_autosummary_accessors.templates_path]

# -- MyST -------------------------------------------------------------------
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

# -- autodoc / autosummary / numpydoc ---------------------------------------
autosummary_generate = True
autosummary_imported_members = True
autodoc_typehints = "none"  # numpydoc's Parameters sections carry the types
autodoc_default_options = {"members": False}
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = True
numpydoc_xref_aliases = {
    "Dataset": "xarray.Dataset",
    "xr.Dataset": "xarray.Dataset",
    "DataArray": "xarray.DataArray",
    "xr.DataArray": "xarray.DataArray",
    "ndarray": "numpy.ndarray",
    "np.ndarray": "numpy.ndarray",
    "array": "numpy.ndarray",
    "Generator": "numpy.random.Generator",
    "DataFrame": "pandas.DataFrame",
    "pd.DataFrame": "pandas.DataFrame",
    "Path": "pathlib.Path",
    "Scene": "granflow.Scene",
    "Silo": "granflow.Silo",
    "Hopper": "granflow.Hopper",
    "Geometry": "granflow.Geometry",
    "Closure": "granflow.Closure",
    "ModelBackend": "granflow.ModelBackend",
    "ParameterSpec": "granflow.ParameterSpec",
    "Estimate": "granflow.Estimate",
    "ModelRegistry": "granflow.ModelRegistry",
    "MetricRegistry": "granflow.MetricRegistry",
    "Figure": "matplotlib.figure.Figure",
    "Axes": "matplotlib.axes.Axes",
    "Client": "distributed.Client",
    "xarray.Dataset": "xarray.Dataset",
    "xarray.DataArray": "xarray.DataArray",
    "numpy.ndarray": "numpy.ndarray",
    "numpy.random.Generator": "numpy.random.Generator",
    "pandas.DataFrame": "pandas.DataFrame",
    "pathlib.Path": "pathlib.Path",
    "os.PathLike": "os.PathLike",
    "mapping": ":term:`python:mapping`",
    "Mapping": "collections.abc.Mapping",
    "Sequence": "collections.abc.Sequence",
    "granflow.Scene": "granflow.Scene",
    "granflow.Closure": "granflow.Closure",
    "matplotlib.figure.Figure": "matplotlib.figure.Figure",
    "matplotlib.axes.Axes": "matplotlib.axes.Axes",
}
# Only the words above (and the aliases numpydoc has built in) become links; every other
# word of a type description ("(low, high)", "path-like", "optional") stays text.
numpydoc_xref_ignore = "all"
numpydoc_validation_checks: set[str] = set()

# -- intersphinx -------------------------------------------------------------
# The inventories are written from the installed packages (docs/_ext/offline_inventories.py):
# the build needs no network. GRANFLOW_DOCS_ONLINE_INVENTORIES=1 fetches the published ones.
import offline_inventories  # noqa: E402

if os.environ.get("GRANFLOW_DOCS_ONLINE_INVENTORIES", "").strip() in ("1", "true", "yes"):
    intersphinx_mapping = {name: (url, None) for name, (url, _) in
                           offline_inventories.PROJECTS.items()}
else:
    intersphinx_mapping = offline_inventories.build_all(HERE / "_build" / "inventories")
intersphinx_timeout = 30

# -- sphinx-gallery ----------------------------------------------------------
# Every script is run with ``--quick`` (its fast defaults). The scripts in
# ``NOT_EXECUTED`` take minutes even then (measured on the 2-core machine: LAMMPS;
# four spot simulations of the paper's silo, about 80 CPU s; the whole quick study)
# and are shown with the output of a saved run in their docstring.
NOT_EXECUTED = ["dem_vs_models.py", "flow_rate.py", "paper_silo.py"]


sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "gallery",
    "filename_pattern": r"/(?!(" + "|".join(n.replace(".", r"\.") for n in NOT_EXECUTED)
                        + r")$)[^/]+\.py$",
    "ignore_pattern": r"third_party_plugin",
    "reset_argv": "granflow_docs.quick_argv",  # every script runs with --quick
    "run_stale_examples": False,
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "abort_on_example_error": False,
    "only_warn_on_example_error": False,
    "matplotlib_animations": False,
    "image_scrapers": ("matplotlib", "granflow_docs.png_scraper"),
    "show_memory": False,
    "min_reported_time": 1,
    "copyfile_regex": "",
}

# -- plot directive (the data-model figure is drawn from real data) -----------
plot_include_source = True
plot_html_show_source_link = False
plot_html_show_formats = False
plot_formats = [("png", 110)]

# -- HTML --------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"granflow {release}"
html_static_path = ["_static"]
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}
html_show_sourcelink = False

# -- nitpicky: names that have no page anywhere --------------------------------
# Last resort, each one a reference in a docstring of a module this site does not document
# (the fix belongs in that docstring: see the list in the docs issue's report).
nitpick_ignore: list[tuple[str, str]] = []
nitpick_ignore_regex: list[tuple[str, str]] = []
