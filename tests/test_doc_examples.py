"""The examples in the documentation run: the ```python blocks of README.md and of each
guide page docs/*.md (not the generated API reference docs/api/), a page's blocks in order
in one fresh namespace, as a reader pasting them one after the other would run them.

The suite's float64 setting (tests/conftest.py) stays as it is: the pages run under float32
and float64 alike and do not choose the dtype. Whatever JAX configuration a page changes
(the persistent compilation cache on the performance page) is restored after it, and a page
runs in a temporary working directory, so that it can write files.

Compilation dominates the run time (a few seconds per program, planar SfM about ten), not
the sizes: the pages keep their programs few and share shapes, and the pages that run in
one process share the compiled programs of equal calls (README.md first).
"""

import pathlib
import re
import textwrap

import jax
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]  # not docs/api/
# a fenced block, possibly indented (inside a list item): its opening fence, its body and a
# closing fence of the same indentation
_FENCE = re.compile(r"^(?P<indent>[ \t]*)```(?P<lang>[\w+-]*)[^\n]*\n(?P<body>.*?)^(?P=indent)```[ \t]*$", re.M | re.S)


def python_blocks(path):
    """The ```python blocks of a page as ``(first_line, source)``, ``first_line`` the
    page line of the block's first source line (1-based)."""
    text = path.read_text()
    out = []
    for match in _FENCE.finditer(text):
        if match["lang"] == "python":
            first_line = text.count("\n", 0, match.start("body")) + 1
            out.append((first_line, textwrap.dedent(match["body"])))
    return out


def run_page(path, namespace=None):
    """Execute a page's python blocks in order in ``namespace`` (a fresh one by default);
    a traceback names the page and its line."""
    namespace = {"__name__": "__main__"} if namespace is None else namespace
    for first_line, source in python_blocks(path):
        # pad with blank lines so that line numbers in a traceback are the page's
        code = compile("\n" * (first_line - 1) + source, str(path.relative_to(ROOT)), "exec")
        exec(code, namespace)
    return namespace


PAGES_WITH_CODE = [p for p in PAGES if python_blocks(p)]


@pytest.mark.slow  # executes the documents
@pytest.mark.parametrize("page", PAGES_WITH_CODE, ids=[p.name for p in PAGES_WITH_CODE])
def test_page_examples_run(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = dict(jax.config.values)
    try:
        run_page(page)
    finally:
        for name, value in before.items():
            if jax.config.values[name] != value:
                jax.config.update(name, value)


def test_the_pages_are_found():
    names = {p.name for p in PAGES_WITH_CODE}
    assert {"README.md", "index.md", "resection.md", "psfm.md"} <= names
    assert not any(p.parent.name == "api" for p in PAGES)


def test_code_blocks_name_their_language():
    """A fence without a language would hide Python from this test; output and shell
    commands are ```text and ```bash."""
    bare = []
    for p in PAGES:
        text = p.read_text()
        for match in _FENCE.finditer(text):
            if not match["lang"]:
                bare.append(f"{p.relative_to(ROOT)}:{text.count(chr(10), 0, match.start()) + 1}")
    assert not bare, bare
