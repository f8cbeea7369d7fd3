"""Shared by the notebook builders: write ``cells`` (``("md" | "code", source)`` pairs) as
``notebooks/<name>`` without outputs (the test suite executes the notebooks)."""

import pathlib

import nbformat as nbf


class Cells(list):
    """``(kind, source)`` pairs, appended by :meth:`md` and :meth:`code` (stripped)."""

    def md(self, source):
        self.append(("md", source.strip()))

    def code(self, source):
        self.append(("code", source.strip()))


def write_notebook(cells, name):
    nb = nbf.v4.new_notebook()
    nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src) for kind, src in cells]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    path = pathlib.Path(__file__).with_name(name)
    nbf.write(nb, path)
    print(f"wrote {path}")
