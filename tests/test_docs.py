"""The documentation site: it builds with warnings as errors, and the code examples of the getting-started page and
the algorithm pages run as written."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
EXAMPLE_PAGES = ["guide/quickstart.md", "modules/pcpmpc.md", "modules/pets.md"]


def python_blocks(page: Path) -> list[str]:
    """The ```python fenced blocks of a MyST page, in order."""
    return re.findall(r"^```python\n(.*?)^```", page.read_text(), flags=re.DOTALL | re.MULTILINE)


def test_docs_build_with_warnings_as_errors(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(DOCS), str(tmp_path / "html")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-5000:]
    index = (tmp_path / "html" / "index.html").read_text()
    assert "modules/pcpmpc.html" in index and "results/value_guided.html" in index
    # the algorithm page renders its parameters from the docstrings, the plots of the results pages are copied
    assert ":param" not in (tmp_path / "html" / "modules" / "pcpmpc.html").read_text()
    assert "plan_range" in (tmp_path / "html" / "modules" / "pcpmpc.html").read_text()
    assert list((tmp_path / "html" / "_images").glob("*.png"))


def test_every_example_page_has_code():
    for page in EXAMPLE_PAGES:
        assert python_blocks(DOCS / page), page


@pytest.mark.parametrize("page", EXAMPLE_PAGES)
def test_docs_examples_run(page, tmp_path, monkeypatch):
    """Each page's blocks run in turn in one namespace, in a scratch folder (the examples save files)."""
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__docs_example__"}
    for block in python_blocks(DOCS / page):
        exec(compile(block, f"{page} example", "exec"), namespace)  # noqa: S102 (running the examples is the test)
