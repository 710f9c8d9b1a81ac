"""Sphinx directives that read granflow's registry at build time.

``.. granflow-parameters:: MODEL``
    the backend's :class:`granflow.ParameterSpec` table (name, units,
    default, allowed values, meaning), exactly what ``granflow models`` shows.
``.. granflow-backend:: MODEL``
    one line each: description, observables, geometries, availability.
``.. granflow-models::``
    every registered backend in one table.

Nothing is copied into the pages: a parameter added to a backend appears in
the next build.
"""

from __future__ import annotations

from typing import Any

from docutils import nodes
from sphinx.util.docutils import SphinxDirective


def _backend(name: str) -> Any:
    import granflow

    registry = granflow.models()
    if name not in registry:
        msg = f"granflow-parameters: no registered model {name!r} (have {sorted(registry)})"
        raise ValueError(msg)
    return registry[name]


def _text(value: Any) -> str:
    return " ".join(str(value).split())


def _literal(value: Any) -> list[nodes.Node]:
    if value is None:
        return [nodes.Text("from the scene")]
    return [nodes.literal(text=repr(value))]


def _units(spec: Any) -> list[nodes.Node]:
    if spec.units in ("", None):
        return [nodes.Text("(none)")]
    return [nodes.literal(text=spec.units)]


def _table(header: list[str], rows: list[list[list[nodes.Node]]],
           widths: list[int]) -> nodes.table:
    """A docutils table (built as nodes: the page may be Markdown or reST)."""
    table = nodes.table(classes=["granflow-table"])
    group = nodes.tgroup(cols=len(header))
    table += group
    for width in widths:
        group += nodes.colspec(colwidth=width)
    head = nodes.thead()
    group += head
    row = nodes.row()
    for title in header:
        row += nodes.entry("", nodes.paragraph(text=title))
    head += row
    body = nodes.tbody()
    group += body
    for cells in rows:
        row = nodes.row()
        for content in cells:
            row += nodes.entry("", nodes.paragraph("", "", *content))
        body += row
    return table


class ParametersDirective(SphinxDirective):
    """The ParameterSpec table of one backend."""

    required_arguments = 1

    def run(self) -> list[nodes.Node]:
        """The table's nodes."""
        backend = _backend(self.arguments[0])
        rows = []
        for spec in backend.parameters:
            meaning: list[nodes.Node] = [nodes.Text(_text(spec.description))]
            if spec.fit:
                meaning += [nodes.Text(" (fitted by "), nodes.literal(text="granflow.fit_b"),
                            nodes.Text(")")]
            rows.append([[nodes.literal(text=spec.name)], _units(spec), _literal(spec.default),
                         [nodes.Text(_text(spec.allowed()))], meaning])
        return [_table(["name", "units", "default", "allowed", "meaning"], rows,
                       [12, 8, 12, 22, 46])]


class BackendDirective(SphinxDirective):
    """Description, observables and geometries of one backend."""

    required_arguments = 1

    def run(self) -> list[nodes.Node]:
        """The list's nodes."""
        backend = _backend(self.arguments[0])
        items: list[tuple[str, list[nodes.Node]]] = [
            ("what it is", [nodes.Text(_text(backend.description))]),
            ("observables", _joined(sorted(backend.observables))),
            ("geometries", _joined(sorted(backend.geometries))),
            ("stochastic", [nodes.Text("yes" if getattr(backend, "stochastic", False)
                                       else "no")]),
        ]
        reason = backend.unavailable_reason()
        if reason:
            items.append(("not available on the machine that built this page",
                          [nodes.Text(_text(reason))]))
        out = nodes.bullet_list()
        for label, content in items:
            para = nodes.paragraph("", "", nodes.strong(text=label), nodes.Text(": "), *content)
            out += nodes.list_item("", para)
        return [out]


def _joined(names: list[str]) -> list[nodes.Node]:
    out: list[nodes.Node] = []
    for i, name in enumerate(names):
        if i:
            out.append(nodes.Text(", "))
        out.append(nodes.literal(text=name))
    return out


class ModelsDirective(SphinxDirective):
    """All registered backends."""

    def run(self) -> list[nodes.Node]:
        """The table's nodes."""
        import granflow

        rows = [[[nodes.literal(text=name)], [nodes.Text(_text(backend.description))],
                 _joined(sorted(backend.observables))]
                for name, backend in sorted(granflow.models().items())]
        return [_table(["model", "what it is", "observables"], rows, [12, 58, 30])]


def quick_argv(gallery_conf: dict[str, Any], script_vars: dict[str, Any]) -> list[str]:
    """sphinx-gallery's ``reset_argv``: every example with its fast defaults.

    A script that writes files (``-o/--outdir``) writes them into a temporary
    folder, not into ``examples/`` (sphinx-gallery runs it there).
    """
    import shutil
    from pathlib import Path

    script = Path(script_vars["src_file"])
    args = ["--quick"]
    if '"--outdir"' in script.read_text(encoding="utf-8"):
        out = _gallery_out(script)
        shutil.rmtree(out, ignore_errors=True)
        args += ["--outdir", str(out)]
    return args


def _gallery_out(script: Any) -> Any:
    import tempfile
    from pathlib import Path

    return Path(tempfile.gettempdir()) / "granflow-docs-gallery" / Path(script).stem


def png_scraper(block: Any, block_vars: dict[str, Any], gallery_conf: dict[str, Any]) -> str:
    """sphinx-gallery image scraper: the PNG figures a script saved into its ``--outdir``.

    The examples draw on :class:`matplotlib.figure.Figure` objects (not pyplot) and
    save them, so the matplotlib scraper sees nothing; this one shows the files.
    """
    import shutil

    from sphinx_gallery.scrapers import figure_rst

    folder = _gallery_out(block_vars["src_file"])
    shown = block_vars.setdefault("granflow_shown_pngs", set())
    new = [p for p in sorted(folder.glob("*.png")) if p not in shown] if folder.is_dir() else []
    paths = []
    for png, target in zip(new, block_vars["image_path_iterator"]):
        shutil.copyfile(png, target)
        paths.append(target)
        shown.add(png)
    return figure_rst(paths, gallery_conf["src_dir"])


# -- references to layered module paths -------------------------------------------
#
# Docstrings inside the package name objects by the module that holds them
# (``granflow.core.presets.choi2005``, ``granflow.analysis.readers.read_piv``),
# while the reference documents each under its public name
# (``granflow.scenes.choi2005``, ``granflow.read_piv``). A reference to the
# layered path is resolved to the public page of the *same object*; anything
# that is not the same object as a documented public name stays unresolved
# (and fails the nitpicky build).

_PUBLIC: dict[int, str] = {}


def _import(dotted: str) -> Any:
    """The object behind a dotted name, or None (attributes first: no deprecated alias)."""
    import importlib

    parts = dotted.split(".")
    try:
        obj: Any = importlib.import_module(parts[0])
    except ImportError:
        return None
    for i, part in enumerate(parts[1:], start=2):
        if hasattr(obj, part):
            obj = getattr(obj, part)
            continue
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except Exception:  # noqa: BLE001 - not a module path
            return None
    return obj


def _public_index(env: Any) -> dict[int, str]:
    if not _PUBLIC:
        import inspect

        for name in env.get_domain("py").objects:
            if not name.startswith(("granflow", "xarray.Dataset.granflow")):
                continue
            obj = _import(name)
            if inspect.isclass(obj) or inspect.isfunction(obj) or inspect.ismodule(obj):
                # the shortest public name wins (granflow.Scene over granflow.core.scene.Scene)
                old = _PUBLIC.get(id(obj))
                if old is None or len(name) < len(old):
                    _PUBLIC[id(obj)] = name
    return _PUBLIC


def _missing_reference(app: Any, env: Any, node: Any, contnode: Any) -> Any:
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "").lstrip("~.")
    candidates = [target]
    module = node.get("py:module")
    if module and not target.startswith("granflow"):
        candidates.append(f"{module}.{target}")
    if not target.startswith("granflow"):
        candidates.append(f"granflow.{target}")
    index = _public_index(env)
    domain = env.get_domain("py")
    from sphinx.util.nodes import make_refnode

    for candidate in candidates:
        if not candidate.startswith("granflow"):
            continue
        obj = _import(candidate)
        if obj is None:
            continue
        public = index.get(id(obj))
        if public is None:
            continue
        entry = domain.objects[public]
        return make_refnode(app.builder, node["refdoc"], entry.docname, entry.node_id,
                            contnode, public)
    # an unqualified name (``deposit``, ``SCENE_FIELDS``) documented exactly once
    if "." not in target:
        matches = {name for name in domain.objects
                   if name.startswith("granflow") and name.endswith("." + target)}
        objects = {id(_import(name)) for name in matches}
        if matches and len(objects) == 1:
            public = min(matches, key=len)
            entry = domain.objects[public]
            return make_refnode(app.builder, node["refdoc"], entry.docname, entry.node_id,
                                contnode, public)
    return None


def setup(app: Any) -> dict[str, Any]:
    """Register the directives and the reference resolver."""
    app.connect("missing-reference", _missing_reference)
    app.add_directive("granflow-parameters", ParametersDirective)
    app.add_directive("granflow-backend", BackendDirective)
    app.add_directive("granflow-models", ModelsDirective)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
