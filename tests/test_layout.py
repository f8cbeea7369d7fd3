"""The package layout: one subpackage or module per paper, an acyclic import graph, private
names shared only through the numerics and the shared core, one model dispatch."""

import ast
import pathlib
import re

import jaxaffine

PKG = pathlib.Path(jaxaffine.__file__).parent
SHARED = ("_numerics", "_core")  # may be imported from anywhere, private names included


def _modules():
    out = {}
    for f in sorted(PKG.rglob("*.py")):
        parts = list(f.relative_to(PKG).with_suffix("").parts)
        is_init = parts[-1] == "__init__"
        if is_init:
            parts = parts[:-1]
        out[".".join(parts)] = (f, is_init)
    return out


def _imports(name, f, is_init):
    """(module imported, names) of every relative import, at any depth of the file."""
    base = name.split(".") if name else []
    if not is_init:
        base = base[:-1]
    for node in ast.walk(ast.parse(f.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            b = base[: len(base) - (node.level - 1)] if node.level > 1 else base
            target = ".".join(b + ([node.module] if node.module else []))
            yield target, [a.name for a in node.names]


def _unit(module: str) -> str:
    """The subpackage (or top-level module) a module belongs to."""
    return module.split(".")[0] if module else ""


def test_import_graph_is_acyclic_and_private_names_stay_home():
    mods = _modules()
    graph = {}
    crossing = []
    for name, (f, is_init) in mods.items():
        for target, names in _imports(name, f, is_init):
            for n in names:
                sub = f"{target}.{n}" if target else n
                dep = sub if sub in mods else target
                graph.setdefault(name, set()).add(dep)
                private = n.startswith("_") and not n.startswith("__")
                if private and _unit(name) != _unit(dep) and _unit(dep) not in SHARED:
                    crossing.append(f"{name} imports {n} from {dep}")
    assert not crossing, crossing
    # the shared layers import nothing above them
    for name, deps in graph.items():
        if _unit(name) == "_numerics":
            assert all(_unit(d) == "_numerics" for d in deps), (name, deps)
        if _unit(name) == "_core":
            assert all(_unit(d) in SHARED for d in deps), (name, deps)
    # acyclic (the package root re-exports everything: edges into it are the lazy imports
    # of the command line, which nothing in the package imports back)
    state = {}

    def visit(n, path):
        if state.get(n) == 1:
            raise AssertionError("import cycle: " + " -> ".join(path + [n]))
        if state.get(n) == 2:
            return
        state[n] = 1
        for d in graph.get(n, ()):
            if d != "" or n == "":
                visit(d, path + [n])
        state[n] = 2

    for n in graph:
        visit(n, [])


def test_each_paper_has_its_home_and_every_subpackage_maps_its_modules():
    for sub, paper in (("_resection", "JMIV 2018"), ("_psfm", "TPAMI")):
        init = PKG / sub / "__init__.py"
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert paper in doc or paper.replace("TPAMI", "PAMI") in doc, sub
    assert "CVIU 2015" in ast.get_docstring(ast.parse((PKG / "_correction.py").read_text()))
    for sub in ("_core", "_numerics", "_resection", "_psfm", "_cli"):
        doc = ast.get_docstring(ast.parse((PKG / sub / "__init__.py").read_text()))
        for f in (PKG / sub).glob("*.py"):
            if f.name != "__init__.py":
                assert f"`.{f.stem}`" in doc, f"{sub}/__init__.py does not map {f.name}"


def test_one_model_dispatch():
    hits = []
    for f in PKG.rglob("*.py"):
        if f.name == "synth.py":
            continue
        for i, line in enumerate(f.read_text().splitlines(), 1):
            if re.search(r"model ?== ?['\"]", line):
                hits.append(f"{f.relative_to(PKG)}:{i}")
    assert len(hits) <= 6, hits


# ----------------------------------------------------------------------------------
# the test suite: test bodies take their programs from tests/_programs

TESTS = pathlib.Path(__file__).resolve().parent

# Every ``jax.jit`` call in a test file (tests/_programs builds the compiled programs),
# with its reason; at most 10.
JIT_EXCEPTIONS = {
    ("test_results.py", "test_a_public_solver_takes_constant_arrays_inside_a_users_jit"): (
        "a public solver called with constant arrays inside a user's own jit is the point"
    ),
    ("test_no_lapack.py", "_lapack_calls"): "lowers (never compiles) the paths to read their custom calls",
    ("test_memory_mappings.py", "<module>"): "the script of a subprocess: the runtime's own mappings (slow tier)",
}


def _jit_calls():
    """(file, enclosing function) of every ``jax.jit(...)`` call in the test files."""
    found = set()
    for f in sorted(TESTS.glob("test_*.py")):
        if f.name == "test_layout.py":
            continue
        tree = ast.parse(f.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef):
                for inner in ast.walk(node):
                    if _is_jit(inner):
                        found.add((f.name, node.name))
        for node in ast.walk(tree):  # code strings run by subprocesses
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and "jax.jit(" in node.value:
                found.add((f.name, "<module>"))
    return found


def _is_jit(node):
    return (
        isinstance(node, ast.Call)
        and isinstance(node.func, ast.Attribute)
        and node.func.attr == "jit"
        and isinstance(node.func.value, ast.Name)
        and node.func.value.id == "jax"
    )


def test_test_bodies_call_jax_jit_only_where_listed():
    assert len(JIT_EXCEPTIONS) <= 10
    assert _jit_calls() == set(JIT_EXCEPTIONS)
