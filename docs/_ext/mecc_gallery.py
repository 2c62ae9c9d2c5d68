"""The example gallery: every script in ``examples/`` run at build time and shown as a page.

For each ``examples/NN_name.py`` the build runs the script in a fresh Python process (in a temporary
folder, ``MECC_EXAMPLES_OUT`` pointing there, matplotlib's Agg backend) and writes
``_generated/examples/NN_name.md``: the script's docstring as the page's text, its code, what it printed
and the PNG figures it wrote (copied to ``_generated/examples/NN_name/``). An example that fails (a
non-zero exit) fails the build with its error, so the pages cannot show stale results.

A page is rebuilt only when the script or the package's code changed (a fingerprint of the script,
``mecc_nlp/`` and ``scenarios/``, kept beside the figures), so a warm build runs nothing.
``docs/examples.md`` is the gallery's index. tests/test_examples.py runs every script at its fast size
(``MECC_EXAMPLES_FAST=1``) and tests this module without Sphinx.

Importing this module needs neither Sphinx nor mecc_nlp.
"""

from __future__ import annotations

import ast
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1]
ROOT = DOCS.parent
EXAMPLES = ROOT / "examples"
GALLERY = DOCS / "_generated" / "examples"
#: What the fingerprint covers beside the script: the code an example runs.
SOURCES = (ROOT / "mecc_nlp", ROOT / "scenarios")
#: The longest one example may take at the full size before the build gives up on it.
TIMEOUT_S = 600


class ExampleError(RuntimeError):
    """An example script failed (or timed out) when the gallery ran it."""


@dataclass(frozen=True)
class Run:
    """What one run of an example gave: its printed output, its figures (in ``folder``) and its time."""

    stdout: str
    figures: tuple[str, ...]
    seconds: float


def examples(folder: Path = EXAMPLES) -> list[Path]:
    """The gallery's scripts, in order: ``NN_name.py`` (two digits, then a name)."""
    return sorted(p for p in folder.glob("[0-9][0-9]_*.py") if p.is_file())


def split(path: Path) -> tuple[str, str, str]:
    """``(title, text, code)``: the docstring's first line, the rest of it, and the code after it."""
    source = path.read_text()
    tree = ast.parse(source)
    doc = ast.get_docstring(tree, clean=True)
    if not doc or not tree.body or not isinstance(tree.body[0], ast.Expr):
        raise ExampleError(f"{path.name}: an example starts with a docstring (its first line is the page's title)")
    title, _, text = doc.partition("\n")
    code = "\n".join(source.splitlines()[tree.body[0].end_lineno :]).strip("\n")
    return title.strip().rstrip("."), text.strip(), code


def run(path: Path, folder: Path, *, fast: bool = False, timeout: float = TIMEOUT_S) -> Run:
    """Run the script in a new Python process with ``folder`` as its current and output folder."""
    env = dict(os.environ)
    env["MECC_EXAMPLES_OUT"] = str(folder)
    env["MPLBACKEND"] = "Agg"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.pop("MECC_EXAMPLES_FAST", None)
    if fast:
        env["MECC_EXAMPLES_FAST"] = "1"
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(
            [sys.executable, str(path)], cwd=folder, env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        raise ExampleError(f"example {path.name} did not finish in {timeout:g} s") from None
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-15:])
        raise ExampleError(f"example {path.name} exited {proc.returncode}:\n{tail}")
    figures = tuple(sorted(p.name for p in folder.glob("*.png")))
    return Run(proc.stdout, figures, seconds)


def page(path: Path, result: Run) -> str:
    """The example's page (MyST Markdown); its figures are in the folder named like the script."""
    title, text, code = split(path)
    name = path.stem
    fence = "````"
    lines = [f"# {title}", "", text, ""] if text else [f"# {title}", ""]
    lines += [
        f"The script: {{download}}`examples/{path.name} <../../../examples/{path.name}>`. Run it with",
        f"`python examples/{path.name}`: it writes its figures to the current folder (or to",
        "`$MECC_EXAMPLES_OUT`); `MECC_EXAMPLES_FAST=1` gives the small size the tests run.",
        "",
        f"{fence}python",
        code,
        fence,
        "",
        "## Output",
        "",
        f"When this page was built (in {result.seconds:.1f} s):",
        "",
        f"{fence}text",
        result.stdout.rstrip("\n") or "(nothing printed)",
        fence,
        "",
    ]
    if result.figures:
        lines += ["## Figures", ""]
        for fig in result.figures:
            lines += [f"![{fig}]({name}/{fig})", ""]
    return "\n".join(lines)


def fingerprint(path: Path, sources: tuple[Path, ...] = SOURCES) -> str:
    """A hash of the script and of every ``.py`` and ``.json`` file of the code it runs."""
    h = hashlib.sha256(path.read_bytes())
    h.update(sys.version.encode())
    for top in sources:
        for f in sorted(top.rglob("*")):
            if f.suffix in (".py", ".json") and f.is_file() and "__pycache__" not in f.parts:
                h.update(str(f.relative_to(top)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()


def build_one(path: Path, out: Path = GALLERY, *, sources: tuple[Path, ...] = SOURCES, fast: bool = False) -> bool:
    """Run one example and write its page and figures, unless they are current; True if it ran."""
    stamp_file = out / path.stem / ".fingerprint"
    stamp = fingerprint(path, sources) + (" fast" if fast else "")
    page_file = out / f"{path.stem}.md"
    if page_file.exists() and stamp_file.exists() and stamp_file.read_text() == stamp:
        return False
    with tempfile.TemporaryDirectory(prefix=f"mecc-example-{path.stem}-") as tmp:
        result = run(path, Path(tmp), fast=fast)
        figures = out / path.stem
        shutil.rmtree(figures, ignore_errors=True)
        figures.mkdir(parents=True)
        for fig in result.figures:
            shutil.copyfile(Path(tmp) / fig, figures / fig)
    page_file.write_text(page(path, result))
    stamp_file.write_text(stamp)
    return True


def build(
    folder: Path = EXAMPLES, out: Path = GALLERY, *, sources: tuple[Path, ...] = SOURCES, fast: bool = False, jobs=None
) -> list[str]:
    """Bring every example's page up to date (two at a time by default); the names of those that ran.
    Pages of scripts that no longer exist are removed."""
    scripts = examples(folder)
    out.mkdir(parents=True, exist_ok=True)
    names = {p.stem for p in scripts}
    for stale in out.glob("*.md"):
        if stale.stem not in names:
            stale.unlink()
            shutil.rmtree(out / stale.stem, ignore_errors=True)
    jobs = jobs or min(2, os.cpu_count() or 1)
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        ran = list(pool.map(lambda p: build_one(p, out, sources=sources, fast=fast), scripts))
    return [p.stem for p, r in zip(scripts, ran) if r]


def _on_builder_inited(app) -> None:
    from sphinx.util import logging

    log = logging.getLogger(__name__)
    t0 = time.perf_counter()
    ran = build(fast=os.environ.get("MECC_EXAMPLES_FAST") == "1")
    if ran:
        log.info("example gallery: ran %s in %.1f s", ", ".join(ran), time.perf_counter() - t0)


def setup(app):
    app.connect("builder-inited", _on_builder_inited)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
