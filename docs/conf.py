"""Sphinx configuration of the documentation site (``make docs``; the pages are docs/*.md, MyST Markdown)."""

import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(DOCS.parent))

import mecc_nlp  # noqa: E402

project = "mecc_nlp"
author = "the mecc_nlp authors"
release = version = mecc_nlp.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "numpydoc",
    "mecc_docs",  # docs/_ext/mecc_docs.py: the generated CLI page, the RPV figures, the docstring check
    "mecc_gallery",  # docs/_ext/mecc_gallery.py: the example gallery, examples/*.py run at build time
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "_ext", "_generated/reproduction/*.md", ".venv"]

# no smart quotes or dashes: a CLI option written --tie outside code stays --tie
smartquotes = False

# MyST: [text](page.md#section) links between the pages resolve by heading slugs
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath", "colon_fence"]

# autodoc + numpydoc: the docstrings are numpydoc; members in source order
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the signatures show them; numpydoc's Parameters sections say the rest
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

nitpicky = True
# names in signatures and docstrings that no page documents (third-party and standard-library types)
nitpick_ignore_regex = [
    # a Markdown link to a folder of the repository (../mecc_nlp/methods/nlp/) is no page of the site: shown as
    # text (links to its files become downloads: docs/_ext/mecc_docs.py); tests/test_docs.py checks that each
    # points at something that exists
    ("myst", r"\.\./.*/"),
    (r"py:.*", r"(np|numpy|scipy|casadi|ca|matplotlib|pathlib|os|typing|collections|concurrent|argparse)\..*"),
    (r"py:.*", r"(ndarray|ArrayLike|Path|PathLike|Callable|Iterable|Iterator|Mapping|Sequence|Any|Figure)"),
]

html_theme = "furo"
html_title = f"mecc_nlp {release}"
html_static_path = []
