"""Program size is a budget, like throughput: every public entry point, compiled at one
small shape (tests/_programs.py), stays within the optimized HLO instruction count
committed in tests/data/hlo_budget.json (written by tests/data/make_hlo_budget.py, 5 %
above the measured size). The count is deterministic for a given jax / jaxlib, unlike a
compile time; XLA:CPU's compile time grows with it, and so does the number of memory
mappings a compiled program holds. Re-unrolling a loop or writing a per-slot copy fails
here."""

import json
import pathlib

import jax
import pytest
from _programs import hlo_instructions

BUDGET = json.loads((pathlib.Path(__file__).parent / "data" / "hlo_budget.json").read_text())


# Another jax / jaxlib release may fuse a little differently: then the budget gets 25 %
# of slack instead of 5 % (an unrolled loop or a copied body adds far more).
SLACK = 1.0 if jax.__version__ == BUDGET["jax"] else 1.2


@pytest.mark.parametrize("name", sorted(BUDGET["entries"]))
def test_program_within_its_hlo_budget(name):
    n = hlo_instructions(name)
    entry = BUDGET["entries"][name]
    budget = int(entry["budget"] * SLACK)
    assert 0 < n <= budget, (
        f"{name}: {n} optimized HLO instructions, over its budget {budget} (measured "
        f"{entry['hlo_instructions']} with jax {BUDGET['jax']}): an unrolled loop or a copied body?"
    )
