"""Sphinx configuration of the sb3_mbrl documentation (Stable-Baselines3's layout: MyST Markdown pages, the Read the
Docs theme, API pages from the docstrings). Build: ``python -m sphinx -W -b html docs docs/_build/html``."""

import datetime
import os
import sys

# the package, importable without installing it (autodoc imports it)
sys.path.insert(0, os.path.abspath(".."))

with open(os.path.join(os.path.dirname(__file__), "..", "sb3_mbrl", "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

project = "sb3_mbrl"
copyright = f"2026-{datetime.date.today().year}, sb3_mbrl contributors"
author = "sb3_mbrl contributors"
version = release = __version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "myst_parser",
    "sphinx_copybutton",
]
myst_enable_extensions = ["colon_fence", "dollarmath"]
myst_heading_anchors = 3  # [text](page.md#a-heading) links
autodoc_typehints = "description"
autodoc_member_order = "bysource"
autodoc_mock_imports = ["ray"]  # the [distributed] extra

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
master_doc = "index"
language = "en"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]
pygments_style = "sphinx"

html_theme = "sphinx_rtd_theme"
html_title = f"sb3_mbrl {__version__}"
html_theme_options = {"navigation_depth": 3}
