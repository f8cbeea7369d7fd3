"""The documentation site: every public name in the API reference, a strict build (broken
links and unresolved references fail), and pages about the user's problem only."""

import os
import pathlib
import re
import subprocess
import sys
import types

import jaxaffine as ja

ROOT = pathlib.Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"


def _public(module):
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n in dir(module) if not n.startswith("_")]
    return {n for n in names if not isinstance(getattr(module, n), types.ModuleType)}


def test_every_public_name_is_in_the_api_reference():
    text = "\n".join(p.read_text() for p in API.glob("*.md"))
    documented = set(re.findall(r"^::: jaxaffine\.(\w+)\s*$", text, flags=re.M))
    missing = sorted(_public(ja) - documented)
    assert not missing, f"not in docs/api/*.md: {missing}"
    # the three public submodules are documented whole, from their __all__
    for sub in ("linalg", "metrics", "synth"):
        assert sub in documented
        module = getattr(ja, sub)
        assert sorted(module.__all__) == sorted(_public(module)), sub
        for name in module.__all__:  # everything listed exists
            assert hasattr(module, name), (sub, name)


_PROCESS = re.compile(
    r"issue [0-9]|the issue's|stop note|the note\b|study note|session|\bwaves?\b|not lent|target of|\bmet\b"
    r"|known gap|so far|during development|not run yet|development (vm|machine)|ci-sized|paper 00[0-9]",
    re.I,
)


def test_pages_speak_of_the_users_problem_only():
    pages = [ROOT / "README.md", ROOT / "CHANGELOG.md", *(ROOT / "docs").rglob("*.md")]
    pages += [p for p in (ROOT / "notebooks").glob("*.ipynb")]
    hits = []
    for p in pages:
        for i, line in enumerate(p.read_text().splitlines(), 1):
            if _PROCESS.search(line):
                hits.append(f"{p.relative_to(ROOT)}:{i}: {line.strip()[:80]}")
    assert not hits, hits


def test_strict_site_build(tmp_path):
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (tmp_path / "site" / "api" / "resection" / "index.html").exists()
