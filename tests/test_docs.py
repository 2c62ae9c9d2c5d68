"""The documentation site, checked without building it (no Sphinx needed): every CLI option is documented,
every public name has a docstring, every relative link and anchor of the Markdown pages resolves, every
page is in the site's table of contents. ``make docs`` builds the site itself (docs/conf.py)."""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.glob("*.md"))
MARKDOWN = [ROOT / "README.md", *PAGES]


def _load_extension():
    spec = importlib.util.spec_from_file_location("mecc_docs", DOCS / "_ext" / "mecc_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ext = _load_extension()


# ------------------------------------------------------------------------------------------ the CLI


def _commands():
    ap = ext.parser()
    return [("", ap)] + list(ext.subcommands(ap).items())


def _option_strings(ap: argparse.ArgumentParser) -> list[str]:
    return [s for a in ext.options(ap) for s in a.option_strings]


def _sections(text: str) -> dict[str, str]:
    """``{"## heading": its text up to the next level-2 heading}``."""
    parts = re.split(r"^(## .*)$", text, flags=re.M)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts) - 1, 2)}


def test_every_command_has_a_section_in_cli_md():
    sections = _sections((DOCS / "cli.md").read_text())
    for name, _ in _commands()[1:]:
        assert f"## `mecc-nlp {name}`" in sections, f"docs/cli.md has no section for mecc-nlp {name}"


def test_every_option_is_documented_in_its_command_section_of_cli_md():
    """The hand-written reference names every option the parser takes, in that command's section (the
    options every command shares: in 'Common to every command')."""
    sections = _sections((DOCS / "cli.md").read_text())
    common = sections["## Common to every command"]
    missing = []
    for name, ap in _commands():
        text = sections.get(f"## `mecc-nlp {name}`", "") if name else common
        for opt in _option_strings(ap):
            if f"`{opt}" not in text and f"`{opt}" not in common:
                missing.append(f"mecc-nlp {name} {opt}".replace("  ", " "))
    assert not missing, "options missing from docs/cli.md: " + ", ".join(missing)


def test_generated_cli_page_lists_every_argument_under_its_command():
    page = ext.cli_markdown()
    sections = _sections(page)
    for name, ap in _commands():
        text = sections[f"## `mecc-nlp {name}`" if name else "## `mecc-nlp`"]
        for action in ext.options(ap):
            if isinstance(action, argparse._SubParsersAction):
                continue
            for opt in action.option_strings or [action.metavar or action.dest]:
                assert f"`{opt}" in text, f"generated page: {opt} missing under mecc-nlp {name}"
        assert ext.usage(ap) in text and ext.usage(ap).startswith(f"usage: mecc-nlp {name}".rstrip())


def test_generated_cli_page_escapes_markdown_in_help():
    ap = argparse.ArgumentParser(prog="x")
    sub = ap.add_subparsers(dest="command")
    p = sub.add_parser("cmd", description="d")
    p.add_argument("--tie", help="C[A] = R*B | a *tie*, e.g. p=0.5*r <here>")
    row = next(line for line in ext.cli_markdown(ap).splitlines() if line.startswith("| `--tie"))
    assert row.count(" | ") == 1 and row.endswith(" |")  # two cells: the help's | does not split them
    assert r"\*tie\*" in row and r"\[A\]" in row and r"\<here\>" in row


def test_generated_cli_page_does_not_depend_on_the_terminal(monkeypatch):
    monkeypatch.setenv("COLUMNS", "40")
    narrow = ext.cli_markdown()
    monkeypatch.setenv("COLUMNS", "250")
    assert ext.cli_markdown() == narrow


# ------------------------------------------------------------------------------------------ docstrings


def test_every_public_name_has_a_docstring():
    missing = ext.undocumented()
    assert not missing, "public names without a docstring (the API reference would leave them out): " + ", ".join(
        missing
    )


def test_public_objects_cover_the_package_and_the_documented_modules():
    import mecc_nlp

    found = ext.public_objects()
    assert {f"mecc_nlp.{n}" for n in mecc_nlp.__all__} <= set(found)
    assert set(ext.API_MODULES) <= set(found)
    assert "mecc_nlp.report.plots.stability_maps" in found
    assert "mecc_nlp.Problem.derive" in found  # methods of the public classes too


def test_api_page_documents_exactly_the_checked_modules():
    text = (DOCS / "api.md").read_text()
    documented = re.findall(r"^\.\. automodule:: (\S+)", text, flags=re.M)
    assert documented == ["mecc_nlp", *ext.API_MODULES]


class _Documented:
    """Here."""

    def method(self):
        """There."""


class _Override(_Documented):
    def method(self):
        pass


def test_docstring_check_can_fail():
    def bare():
        pass

    @dataclasses.dataclass
    class Bare:
        x: int

    assert ext.own_doc(bare) == ""
    assert ext.own_doc(Bare) == ""  # the dataclass's generated "Bare(x: int)" is no docstring
    assert ext.own_doc(property(lambda self: 1)) == ""
    assert ext.own_doc(_Documented) == "Here."
    assert ext.own_doc(_Override.method) == "There."  # inherited, as autodoc shows it


# ------------------------------------------------------------------------------------------ links


LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", flags=re.M | re.S)


def slug(heading: str) -> str:
    """A heading's anchor as GitHub and MyST make it: lower case, punctuation dropped, spaces to '-'."""
    text = re.sub(r"[`*]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = FENCE.sub("", path.read_text())
    return {slug(h) for h in re.findall(r"^#{1,6} (.*)$", text, flags=re.M)}


def links(path: Path) -> list[str]:
    return LINK.findall(FENCE.sub("", path.read_text()))


def test_slug():
    assert slug("`mecc-nlp design`") == "mecc-nlp-design"
    assert slug("H2 problems and COMPleib") == "h2-problems-and-compleib"
    assert slug("Verification: first and second order") == "verification-first-and-second-order"


@pytest.mark.parametrize("page", MARKDOWN, ids=lambda p: p.name)
def test_relative_links_point_at_files_and_anchors_that_exist(page):
    broken = []
    for target in links(page):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto: ...
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target} (no heading #{anchor} in {dest.name})")
    assert not broken, f"{page.relative_to(ROOT)}: " + "; ".join(broken)


def test_link_check_can_fail(tmp_path):
    page = tmp_path / "a.md"
    page.write_text("# A\n\n[x](b.md) [y](#a) [z](#nope)\n```\n[not a link](c.md)\n```\n")
    assert links(page) == ["b.md", "#a", "#nope"]
    assert anchors(page) == {"a"}


def test_every_page_is_in_the_sites_table_of_contents():
    index = (DOCS / "index.md").read_text()
    tree = re.search(r"```\{toctree\}\n(.*?)```", index, flags=re.S).group(1)
    entries = {line.strip() for line in tree.splitlines() if line.strip() and not line.startswith(":")}
    pages = {p.stem for p in PAGES} - {"index"}
    assert pages <= entries, f"pages not in docs/index.md's toctree: {sorted(pages - entries)}"
    assert "_generated/cli-options" in entries


def test_getting_started_includes_the_readme_between_its_markers():
    readme = (ROOT / "README.md").read_text()
    page = (DOCS / "getting-started.md").read_text()
    for marker in re.findall(r':(?:start-after|end-before): "(.*)"', page):
        assert readme.count(marker) == 1, f"README.md must hold the marker {marker!r} once"
    assert len(readme.splitlines()) <= 150, "the README is the front page: keep it under about 150 lines"
