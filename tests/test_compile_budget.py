"""The compile budget of the default tier (tests/conftest.py): its data are consistent with
the test files, and a run over the budget fails."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

TESTS = pathlib.Path(__file__).resolve().parent
BUDGET = json.loads((TESTS / "data" / "compile_budget.json").read_text())


def test_budget_data_name_existing_files_and_fit_the_budget():
    assert BUDGET["total"] <= 260  # a ceiling that only comes down
    files = BUDGET["files"]
    assert files, "per-file counts missing: JAXAFFINE_WRITE_COMPILE_COUNTS=1 python -m pytest -n 2 tests"
    for name, n in files.items():
        assert (TESTS / name).is_file(), name
        assert isinstance(n, int) and n >= 0, (name, n)
    assert sum(files.values()) == BUDGET["measured_total"] <= BUDGET["total"]


@pytest.mark.slow  # starts another pytest process
@pytest.mark.parametrize("budget, fails", [(0, True), (1000, False)])
def test_a_run_over_the_budget_fails(tmp_path, budget, fails):
    env = dict(os.environ, JAXAFFINE_COMPILE_BUDGET=str(budget))
    env.pop("JAXAFFINE_WRITE_COMPILE_COUNTS", None)
    env.pop("PYTEST_XDIST_WORKER", None)
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", "0", str(TESTS / "test_cameras.py")],
        capture_output=True,
        text=True,
        env=env,
        cwd=TESTS.parent,
        timeout=600,
    )
    out = proc.stdout + proc.stderr
    assert "programs compiled (the default tier's budget: " + str(budget) + ")" in out, out[-3000:]
    compiled = int(out.split(" programs compiled")[0].split()[-1])
    assert compiled > 0, out[-3000:]  # the count sees the programs, even when they come from the cache
    if fails:
        assert proc.returncode == 1 and "FAILED: the tests compiled" in out, out[-3000:]
    else:
        assert proc.returncode == 0 and "FAILED" not in out, out[-3000:]
