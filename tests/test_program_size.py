"""Program size is a budget, like throughput: every public entry point's eager program, at
its canonical problem (tests/_programs/eager.py, the calls the other tests make), stays
within the optimized HLO instruction count committed in tests/data/hlo_budget.json
(written by tests/data/make_hlo_budget.py, 5 % above the measured size). The count is
deterministic for a given jax / jaxlib, unlike a compile time; XLA:CPU's compile time
grows with it, and so does the number of memory mappings a compiled program holds.
Re-unrolling a loop or writing a per-slot copy fails here.

The families' gradient programs (``jit`` of the solvers' forward pass, JVP and VJP, the
programs the derivative tests evaluate) have budgets too. Each entry runs in its family's
worker (``xdist_group``), where the family's tests call the same program: reading its
HLO reuses the compiled executable."""

import json
import pathlib

import jax
import pytest
from _programs import count_hlo, eager
from _programs import psfm as PF
from _programs import resection as RS

BUDGET = json.loads((pathlib.Path(__file__).parent / "data" / "hlo_budget.json").read_text())
ENTRIES = eager.entries()


# Another jax / jaxlib release may fuse a little differently: then the budget gets 20 %
# of slack instead of 5 % (an unrolled loop or a copied body adds far more).
SLACK = 1.0 if jax.__version__ == BUDGET["jax"] else 1.2


def test_the_budget_covers_every_entry():
    assert set(BUDGET["entries"]) == set(ENTRIES)


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.xdist_group(ENTRIES[n].family)) for n in sorted(BUDGET["entries"])]
)
def test_program_within_its_hlo_budget(name):
    n = eager.hlo_instructions(ENTRIES[name])
    entry = BUDGET["entries"][name]
    budget = int(entry["budget"] * SLACK)
    assert 0 < n <= budget, (
        f"{name}: {n} optimized HLO instructions, over its budget {budget} (measured "
        f"{entry['hlo_instructions']} with jax {BUDGET['jax']}): an unrolled loop or a copied body?"
    )


# the families' gradient programs (forward, JVP and VJP of the solvers, one linearisation;
# tests/_programs GradCheck), in the family's worker that evaluates them
GRADIENT_PROGRAMS = {"resection": ("affine_resection", RS.grads), "psfm": ("psfm", PF.grads)}


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.xdist_group(f)) for n, (f, _) in GRADIENT_PROGRAMS.items()]
)
def test_gradient_program_within_its_hlo_budget(name):
    assert set(BUDGET["gradient_programs"]) == set(GRADIENT_PROGRAMS)
    n = count_hlo(GRADIENT_PROGRAMS[name][1]().lowered().compile().as_text())
    entry = BUDGET["gradient_programs"][name]
    budget = int(entry["budget"] * SLACK)
    assert 0 < n <= budget, f"{name} gradient program: {n} optimized HLO instructions, over its budget {budget}"
