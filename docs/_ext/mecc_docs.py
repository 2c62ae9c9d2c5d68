"""The documentation site's own Sphinx extension, and the pieces tests/test_docs.py checks without Sphinx.

- the CLI reference ``_generated/cli-options.md``, written from ``mecc_nlp.cli._parser()`` at every build
  (:func:`cli_markdown`), so that it cannot drift from the parser;
- the RPV figures of ``mecc-nlp reproduce`` in ``_generated/reproduction/`` (made when missing: about
  20 s; ``make docs`` removes them first so that they are always the current code's);
- a warning, an error under ``sphinx-build -W``, for every documented object without a docstring
  (autodoc renders an empty entry silently), and the list of public objects the site documents
  (:func:`public_objects`), which the test checks for docstrings too.

Importing this module needs mecc_nlp, not Sphinx.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import os
import re
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1]
GENERATED = DOCS / "_generated"
CLI_PAGE = GENERATED / "cli-options.md"
REPRODUCTION = GENERATED / "reproduction"
FIGURES = ("stability_map.png", "margin_map.png", "table2_eigenvalues.png", "cost_vs_n.png")

#: The modules the API reference documents beside the package's ``__all__`` (docs/api.md).
API_MODULES = (
    "mecc_nlp.analysis.postcheck",
    "mecc_nlp.analysis.margins",
    "mecc_nlp.analysis.sensitivity",
    "mecc_nlp.analysis.certificate",
    "mecc_nlp.forms.transform",
    "mecc_nlp.forms.discrete",
    "mecc_nlp.forms.compensator",
    "mecc_nlp.forms.h2",
    "mecc_nlp.forms.interop",
    "mecc_nlp.forms.schedule",
    "mecc_nlp.studies.baseline",
    "mecc_nlp.studies.refine",
    "mecc_nlp.studies.sweep",
    "mecc_nlp.studies.convergence",
    "mecc_nlp.report.plots",
)


# ---------------------------------------------------------------------------------------------------------
# The CLI reference


def parser() -> argparse.ArgumentParser:
    """The ``mecc-nlp`` parser, as the command builds it."""
    from mecc_nlp.cli import _parser

    return _parser()


def subcommands(ap: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """``{"design": its parser, ...}`` in the order the command defines them."""
    for action in ap._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices.items())
    return {}


def options(ap: argparse.ArgumentParser) -> list[argparse.Action]:
    """The parser's arguments (options and positionals) as argparse holds them."""
    return list(ap._actions)


_MD_SPECIAL = re.compile(r"([\\`*_\[\]<>|#~])")


def _md(text: str) -> str:
    """Plain text safe in a Markdown table cell (no emphasis, links or cell breaks from the help's symbols)."""
    return _MD_SPECIAL.sub(r"\\\1", " ".join(str(text).split()))


def _names(action: argparse.Action) -> str:
    if not action.option_strings:
        return f"`{action.metavar or action.dest}`"
    arg = ""
    if action.nargs != 0:
        if action.choices is not None:
            arg = " {" + ",".join(str(c) for c in action.choices) + "}"
        else:
            arg = " " + (action.metavar or action.dest.upper())
    return ", ".join(f"`{s}{arg}`" for s in action.option_strings)


def _row(action: argparse.Action) -> str:
    help_text = "" if action.help in (None, argparse.SUPPRESS) else action.help
    extra = []
    if action.required and action.option_strings:
        extra.append("required")
    if isinstance(action, argparse._AppendAction) and "repeatable" not in help_text:
        extra.append("repeatable")
    if action.default not in (None, False, argparse.SUPPRESS, [], "") and action.nargs != 0:
        extra.append(f"default: {action.default}")
    if action.choices is not None and not action.option_strings:
        extra.append("one of " + ", ".join(map(str, action.choices)))
    cell = _md(help_text)
    if extra:
        cell += (" " if cell else "") + "(" + _md("; ".join(extra)) + ")"
    return f"| {_names(action)} | {cell} |"


#: The width the usage lines are wrapped to (argparse would take the terminal's: the page would change).
USAGE_WIDTH = 80


def usage(ap: argparse.ArgumentParser) -> str:
    """The parser's usage line(s), wrapped to :data:`USAGE_WIDTH` whatever the terminal."""
    formatter = ap.formatter_class(prog=ap.prog, width=USAGE_WIDTH)
    formatter.add_usage(ap.usage, ap._actions, ap._mutually_exclusive_groups)
    return formatter.format_help().strip()


def cli_markdown(ap: argparse.ArgumentParser | None = None) -> str:
    """The generated CLI reference: every command's usage and a table of every argument, from the parser."""
    ap = ap or parser()
    lines = [
        "# Every option (generated)",
        "",
        "Generated from the `mecc-nlp` parser (`mecc_nlp.cli`) at every build of the site, so it lists",
        "exactly the options the command takes: the same text as `mecc-nlp COMMAND --help`. What the",
        "options mean, with examples, exit codes and the files written: [the CLI reference](../cli.md).",
        "",
        "## `mecc-nlp`",
        "",
        _md(ap.description or ""),
        "",
        "```text",
        usage(ap),
        "```",
        "",
        "| argument | meaning |",
        "|---|---|",
    ]
    lines += [_row(a) for a in options(ap) if not isinstance(a, argparse._SubParsersAction)]
    for name, sub in subcommands(ap).items():
        lines += ["", f"## `mecc-nlp {name}`", "", _md(sub.description or ""), "", "```text"]
        lines += [usage(sub), "```", "", "| argument | meaning |", "|---|---|"]
        lines += [_row(a) for a in options(sub)]
        if sub.epilog:
            lines += ["", "```text", sub.epilog.strip(), "```"]
    return "\n".join(lines) + "\n"


def write_if_changed(path: Path, text: str) -> None:
    """Write ``text`` unless the file already holds it (so that a warm build re-reads nothing)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


# ---------------------------------------------------------------------------------------------------------
# The public API and its docstrings


def _defined_in(obj, module) -> bool:
    return getattr(obj, "__module__", None) == module.__name__


def public_objects() -> dict[str, object]:
    """``{"mecc_nlp.design": design, ..., "mecc_nlp.report.plots.convergence": ...}``: every name in
    ``mecc_nlp.__all__``, every public function and class defined in :data:`API_MODULES` (their
    ``__all__`` where they have one), and those classes' public methods and properties."""
    import mecc_nlp

    found: dict[str, object] = {}

    def add_class_members(qual: str, cls) -> None:
        for name, member in vars(cls).items():
            if name.startswith("_"):
                continue
            if isinstance(member, (staticmethod, classmethod)):
                member = member.__func__
            if inspect.isfunction(member) or isinstance(member, property):
                found[f"{qual}.{name}"] = member

    for name in mecc_nlp.__all__:
        obj = getattr(mecc_nlp, name)
        found[f"mecc_nlp.{name}"] = obj
        if inspect.isclass(obj):
            add_class_members(f"mecc_nlp.{name}", obj)
    for modname in API_MODULES:
        module = importlib.import_module(modname)
        found[modname] = module
        names = getattr(module, "__all__", None)
        for name, obj in vars(module).items():
            if names is not None:
                if name not in names:
                    continue
            elif name.startswith("_") or not (inspect.isfunction(obj) or inspect.isclass(obj)):
                continue
            elif not _defined_in(obj, module):
                continue
            found[f"{modname}.{name}"] = obj
            if inspect.isclass(obj) and _defined_in(obj, module):
                add_class_members(f"{modname}.{name}", obj)
    return found


def own_doc(obj) -> str:
    """The object's own docstring (not one inherited from a base class or from ``object``)."""
    if isinstance(obj, property):
        return (obj.__doc__ or "").strip()
    # a method overriding a documented one inherits its docstring (as autodoc shows it)
    doc = obj.__dict__.get("__doc__") if inspect.isclass(obj) else inspect.getdoc(obj)
    if inspect.isclass(obj) and doc is not None and _is_dataclass_default(obj, doc):
        return ""
    return (doc or "").strip()


def _is_dataclass_default(cls, doc: str) -> bool:
    """A dataclass without a docstring gets ``"Name(field: type, ...)"``: that is no documentation."""
    return doc.startswith(cls.__name__ + "(")


def undocumented() -> list[str]:
    """The public objects of :func:`public_objects` without a docstring of their own."""
    return sorted(q for q, obj in public_objects().items() if not own_doc(obj))


# ---------------------------------------------------------------------------------------------------------
# Sphinx


def _reproduce_figures() -> None:
    if all((REPRODUCTION / f).exists() for f in FIGURES):
        return
    import contextlib
    import io

    from mecc_nlp import cli

    with contextlib.redirect_stdout(io.StringIO()):  # the tables: written to tables.md as well
        code = cli.main(["reproduce", "--out", str(REPRODUCTION), "--quiet"])
    missing = [f for f in FIGURES if not (REPRODUCTION / f).exists()]
    if code != 0 or missing:
        raise RuntimeError(f"mecc-nlp reproduce exited {code}; figures missing: {', '.join(missing) or 'none'}")


def _on_builder_inited(app) -> None:
    write_if_changed(CLI_PAGE, cli_markdown())
    _reproduce_figures()


def _on_skip_member(app, what, name, obj, skip, options):
    """autodoc leaves a member without a docstring out silently: a public one is a warning here."""
    from sphinx.util import logging

    if inspect.ismethod(obj):  # a classmethod, bound
        obj = obj.__func__
    if name.startswith("_") or not (inspect.isfunction(obj) or inspect.isclass(obj) or isinstance(obj, property)):
        return None
    code = obj.fget if isinstance(obj, property) else obj
    module = getattr(code, "__module__", None) or ""
    if not own_doc(obj) and module.startswith("mecc_nlp"):
        where = getattr(code, "__qualname__", name)
        logging.getLogger(__name__).warning(
            "%s.%s has no docstring: the API reference would leave it out",
            module,
            where,
            type="mecc",
            subtype="docstring",
        )
    return None


def lookup(dotted: str):
    """The Python object a dotted name names (a module, then attributes), or None."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        except Exception:  # a module that fails on import is no target
            return None
        try:
            for attr in parts[cut:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return None
        return obj
    return None


def _contexts(node) -> list[str]:
    """Where a name in a docstring may be relative to: the documented object's own module and class
    (from the node's source, ``docstring of mecc_nlp.x.f``), the current module and class, the package."""
    out = []
    m = re.search(r"docstring of ([\w.]+)", str(node.source or ""))
    if m:
        parts = m.group(1).split(".")
        out += [".".join(parts[:k]) for k in range(len(parts), 0, -1)]
        obj = lookup(m.group(1))
        own = getattr(obj, "__module__", None) or getattr(getattr(obj, "fget", None), "__module__", None)
        if own:
            out.append(own)
    module, cls = node.get("py:module"), node.get("py:class")
    if module and cls:
        out.append(f"{module}.{cls}")
    if module:
        out.append(module)
    out.append("mecc_nlp")
    return list(dict.fromkeys(out))


def _documented(env) -> dict[int, str]:
    """``{id(object): its documented full name}`` over every object the Python domain holds."""
    cache = getattr(env, "_mecc_documented", None)
    if cache is None:
        cache = {}
        for name in env.get_domain("py").objects:
            obj = lookup(name)
            if obj is not None and not isinstance(obj, (int, float, str, bool, tuple)):
                cache.setdefault(id(obj), name)
        env._mecc_documented = cache
    return cache


def _on_missing_reference(app, env, node, contnode):
    """A Python name autodoc did not find where Sphinx looked (``Problem`` in mecc_nlp.forms.h2, documented
    as ``mecc_nlp.Problem``; a module constant from a re-exported function): resolve it as Python does and
    link to where the site documents that object; a real object the site does not document (a private
    helper, a standard-library base) is shown as code without a link. A name that names nothing stays a
    warning, so a stale or mistyped reference fails the build."""
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip("~.")
    for context in [""] + _contexts(node):
        obj = lookup(f"{context}.{target}" if context else target)
        if obj is None:
            continue
        name = _documented(env).get(id(obj)) if not isinstance(obj, (int, float, str, bool, tuple)) else None
        if name is None and not isinstance(obj, (int, float, str, bool, tuple)):
            return contnode
        if name is None:  # a constant: documented under its module's name if at all
            name = f"{context}.{target}" if context else target
            if name not in env.get_domain("py").objects:
                return contnode
        return (
            env.get_domain("py").resolve_xref(env, node["refdoc"], app.builder, "obj", name, node, contnode) or contnode
        )
    return None


def _on_doctree_read(app, doctree) -> None:
    """A Markdown link to a file of the repository outside docs/ (``../README.md``,
    ``../benchmarks/RESULTS.md``) is no page of the site: make it a download link, so that the site
    carries the file, instead of text (MyST drops such links, with a warning)."""
    from sphinx import addnodes

    srcdir = Path(app.srcdir).resolve()
    root = srcdir.parent
    for node in list(doctree.findall(addnodes.pending_xref)):
        if node.get("refdomain") != "doc" or node.get("reftype") != "myst":
            continue
        target = Path(node["reftarget"])
        if not target.is_absolute() or target.is_relative_to(srcdir):
            continue
        path = next((target.with_suffix(s) for s in (".md", ".rst") if target.with_suffix(s).is_file()), None)
        if path is None or not path.resolve().is_relative_to(root):
            continue  # MyST then warns: the link names nothing there
        here = (srcdir / node["refdoc"]).parent
        link = addnodes.download_reference(
            "", "", reftarget=os.path.relpath(path.resolve(), here), refdoc=node["refdoc"]
        )
        link += node.children
        node.replace_self(link)


def setup(app):
    app.connect("doctree-read", _on_doctree_read, priority=400)  # before Sphinx collects the downloads
    app.connect("missing-reference", _on_missing_reference)
    app.connect("builder-inited", _on_builder_inited)
    app.connect("autodoc-skip-member", _on_skip_member)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
