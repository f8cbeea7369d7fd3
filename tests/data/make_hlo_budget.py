"""Write tests/data/hlo_budget.json: the optimized HLO instruction count of every public
entry point's eager program at its canonical problem (tests/_programs/eager.py) and of
the families' gradient programs (forward, JVP and VJP of the solvers), and its budget
(the count plus 5 %, rounded up to a multiple of 10). Run after a change that
shrinks or deliberately grows a program:

    python tests/data/make_hlo_budget.py

tests/test_program_size.py fails when a program exceeds its budget (a loop unrolled
again, a copy per slot or candidate, a sub-solver compiled twice).
"""

import json
import math
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)  # the tests' setting: the canonical problems are float64

from _programs import count_hlo, eager  # noqa: E402
from _programs import psfm as PF  # noqa: E402
from _programs import resection as RS  # noqa: E402

# the families' gradient programs (tests/_programs: GradCheck), by family
GRADIENT_PROGRAMS = {"resection": RS.grads, "psfm": PF.grads}


def main():
    rows = {}
    for name, entry in eager.entries().items():
        n = eager.hlo_instructions(entry)
        rows[name] = {"hlo_instructions": n, "budget": int(math.ceil(1.05 * n / 10) * 10)}
        print(f"{name:45s} {n:7d}  budget {rows[name]['budget']}", flush=True)
    grads = {}
    for name, program in GRADIENT_PROGRAMS.items():
        n = count_hlo(program().lowered().compile().as_text())
        grads[name] = {"hlo_instructions": n, "budget": int(math.ceil(1.05 * n / 10) * 10)}
        print(f"gradient program {name:28s} {n:7d}  budget {grads[name]['budget']}", flush=True)
    payload = {"jax": jax.__version__, "dtype": "float64", "entries": rows, "gradient_programs": grads}
    (HERE / "hlo_budget.json").write_text(json.dumps(payload, indent=1) + "\n")


if __name__ == "__main__":
    main()
