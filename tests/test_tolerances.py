"""Every tolerance is a named function of the dtype in ``jaxaffine/_numerics/tolerances.py``:
no other module of the package writes an ``eps`` multiple or power with a bare number,
compares against a tiny bare float, or reads ``finfo(...).eps`` / ``.tiny`` itself."""

import ast
import pathlib

import jax.numpy as jnp
import numpy as np
import pytest

import jaxaffine
from jaxaffine._numerics import tolerances as tol

PKG = pathlib.Path(jaxaffine.__file__).parent
HOME = PKG / "_numerics" / "tolerances.py"
TINY_LITERAL = 1e-6  # a nonzero float literal below this is a tolerance (outside a coefficient table)
ROOTS = ("sqrt", "cbrt", "rsqrt")  # a root of eps is an eps power


def _is_number(node) -> bool:
    if isinstance(node, ast.Constant):
        return isinstance(node.value, (int, float)) and not isinstance(node.value, bool)
    if isinstance(node, ast.UnaryOp):
        return _is_number(node.operand)
    if isinstance(node, ast.BinOp):
        return _is_number(node.left) and _is_number(node.right)
    return False


def _eps_aliases(tree) -> set:
    """Names bound to an ``eps`` value anywhere in the module (``e = eps(dtype)``, ``e, t =
    jnp.finfo(d).eps, ...``)."""
    names = set()
    for _ in range(2):  # an alias of an alias
        for node in ast.walk(tree):
            if isinstance(node, ast.Assign):
                for target in node.targets:
                    pairs = [(target, node.value)]
                    if isinstance(target, ast.Tuple) and isinstance(node.value, ast.Tuple):
                        pairs = list(zip(target.elts, node.value.elts))
                    names |= {t.id for t, v in pairs if isinstance(t, ast.Name) and _is_eps(v, names)}
    return names


def _is_eps(node, aliases) -> bool:
    if isinstance(node, ast.Name):
        return node.id == "eps" or node.id in aliases
    if isinstance(node, ast.Attribute):
        return node.attr == "eps"
    if isinstance(node, ast.Call):
        f = node.func
        name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
        if name == "eps":
            return True
        return name in ROOTS and len(node.args) == 1 and _is_eps(node.args[0], aliases)
    return False


def _factors(node):
    """The operands of a chain of ``*`` and ``/``."""
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Mult, ast.Div)):
        return _factors(node.left) + _factors(node.right)
    return [node]


def _tables(tree) -> set:
    """The ids of the literals of coefficient tables (tuples / lists of ≥ 4 numbers)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Tuple, ast.List)) and len(node.elts) >= 4 and all(map(_is_number, node.elts)):
            out |= {id(n) for e in node.elts for n in ast.walk(e)}
    return out


def offences(source: str, name: str) -> list:
    """``file:line: what`` for each bare tolerance in ``source``."""
    tree = ast.parse(source)
    aliases = _eps_aliases(tree)
    table = _tables(tree)
    found = set()
    for node in ast.walk(tree):
        what = None
        if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Mult, ast.Div)):
            fs = _factors(node)
            if any(_is_eps(f, aliases) for f in fs) and any(map(_is_number, fs)):
                what = "an eps multiple with a bare number"
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow) and _is_eps(node.left, aliases):
            what = "an eps power"
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", None) in ROOTS and _is_eps(node, aliases):
            what = "an eps root"
        elif isinstance(node, ast.Constant) and isinstance(node.value, float) and id(node) not in table:
            if 0 < abs(node.value) < TINY_LITERAL:
                what = f"a bare tolerance {node.value!r}"
        elif isinstance(node, ast.Attribute) and node.attr in ("eps", "tiny"):
            f = node.value.func if isinstance(node.value, ast.Call) else None
            if f is not None and getattr(f, "attr", getattr(f, "id", None)) == "finfo":
                what = f"finfo(...).{node.attr} (use tolerances.{node.attr})"
        if what:
            found.add((node.lineno, what))
    return [f"{name}:{line}: {what}" for line, what in sorted(found)]


def _package_offences():
    out = []
    for f in sorted(PKG.rglob("*.py")):
        if f != HOME:
            out += offences(f.read_text(), str(f.relative_to(PKG.parent)))
    return out


def test_no_module_writes_a_tolerance_of_its_own():
    found = _package_offences()
    assert not found, f"{len(found)} bare tolerances (name them in jaxaffine/_numerics/tolerances.py):\n" + "\n".join(
        found
    )


@pytest.mark.parametrize(
    "line",
    [
        "x = 64 * eps",
        "x = eps ** 0.625",
        "x = 1e3 * eps(dtype)",
        "x = jnp.finfo(x).eps * 4",
        "x = lam * 1e3 * eps(d) * s",
        "e = eps(d)\ny = (10 * e) ** 2",
        "e, t = jnp.finfo(d).eps, 1\ny = t * e / 6",
        "x = 16 * jnp.sqrt(jnp.finfo(d).eps)",
        "x = y > 1e-12",
        "t = 1e-30 if f64 else 1e-18",
        "t = jnp.finfo(d).tiny",
    ],
)
def test_the_scan_finds_bare_tolerances(line):
    assert offences(line, "m.py"), line


@pytest.mark.parametrize(
    "line",
    [
        "x = eps(d) * s",
        "x = rank_tolerance(d) * s[0]",
        "x = (1.5, -2e-7, 3e-9, 4e-10)",
        "x = 2 * y",
        "x = tiny(d)",
    ],
)
def test_the_scan_passes_named_tolerances(line):
    assert not offences(line, "m.py"), line


def test_every_tolerance_is_a_float_of_the_dtype():
    names = [n for n, f in vars(tol).items() if callable(f) and getattr(f, "__module__", None) == tol.__name__]
    assert len(names) >= 10
    for name in names:
        f = getattr(tol, name)
        assert f.__doc__, name
        for dtype in (jnp.float32, jnp.float64):
            v = f(dtype)
            assert isinstance(v, float) and np.isfinite(v) and v > 0, (name, dtype, v)
        # a tolerance that does not follow the dtype is a bare literal under a name
        assert f(jnp.float32) != f(jnp.float64), name
