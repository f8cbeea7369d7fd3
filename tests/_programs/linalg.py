"""The closed-form and fixed-loop linear algebra (``jaxaffine.linalg``), in the core
group's worker.

- `closed` (float64, and float32 with ``dtype``): ``jit(vmap)`` over chunks of `CHUNK`
  problems of every closed form on one (2, 2), one (2, 3) and one (3, 3) matrix, a
  scalar and a 3-vector (unused inputs are zeros).
- `single`: ``eigh_sym3`` and ``svd2`` of one matrix, unbatched (a program with other
  fusions than the batched one: vmap == loop).
- `dense`: the one-sided Jacobi SVD at (`JACOBI`), the singular values of a (30, 2) matrix,
  a fixed-loop Cholesky solve at (12, 12), the top-2 SVD at (`TOP`).
- `grads`: check_grads (`GradCheck`) of the closed forms in general position, at repeated
  values (where smooth), at degenerate points, and of the top-2 SVD's rank-2
  approximation.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxaffine._numerics import linalg as L
from jaxaffine._numerics.sums import multi_sum
from jaxaffine.linalg import top_svd

from . import Batched, GradCheck, Single

CHUNK = 4096
JACOBI = (50, 16)
TOP = (24, 50)


def _sym(x):
    return x + x.T


def _closed(A22, A23, S33, s, x3):
    return {
        "svd2": L.svd2(A22),
        "svd2x3": L.svd2x3(A23),
        "polar2": L.polar2(A22),
        "eigh2": L.eigh_sym2(A22),
        "eigh3": L.eigh_sym3(S33),
        "sqrtm": L.sqrtm_psd2(A22),
        "rank1": L.rank1_factor(S33),
        "cubic": L._cubic_top_root(s),
        "frozen": (L.frozen(x3), L.frozen(x3 > 0)),
    }


@functools.cache
def _closed_program(dtype):
    return Batched(_closed, CHUNK)


def closed(A22=None, A23=None, S33=None, s=None, x3=None, dtype=np.float64):
    """The closed forms on ``n`` inputs (each given input has leading axis ``n``)."""
    given = [a for a in (A22, A23, S33, s, x3) if a is not None]
    n = len(given[0])
    shapes = ((2, 2), (2, 3), (3, 3), (), (3,))
    a = [
        np.zeros((n,) + sh, dtype) if x is None else np.asarray(x, dtype)
        for x, sh in zip((A22, A23, S33, s, x3), shapes)
    ]
    return _closed_program(np.dtype(dtype).name)(*a)


@functools.cache
def single():
    return Single(lambda S, A: (L.eigh_sym3(S), L.svd2(A)))


def _dense(Aj, As, B, b, At):
    return {
        "jacobi": L.jacobi_svd(Aj),
        "singular_values": L.singular_values(As),
        "cho_solve": L.cho_solve(L.cholesky(B), b),
        "top2": top_svd(At, 2),
    }


@functools.cache
def dense():
    return Batched(_dense, 8)


def dense_call(jacobi=None, sv=None, chol=None, top=None):
    """The dense routines on one input each (zeros where not given), padded to the
    program's shapes; returns the outputs of problem 0."""
    Aj = np.zeros(JACOBI) if jacobi is None else jacobi
    As = np.zeros((30, 2)) if sv is None else sv
    B, b = (np.eye(12), np.zeros(12)) if chol is None else chol
    At = np.zeros(TOP) if top is None else top
    out = dense()(Aj[None], As[None], B[None], b[None], At[None])
    import jax

    return jax.tree.map(lambda x: x[0], out)


def _pad(A, shape):
    out = np.zeros(shape)
    out[: A.shape[0], : A.shape[1]] = A
    return out


GRAD_FUNS = {
    "svd2 values": (lambda A: (L.svd2(A)[1],), (2, 2)),
    "svd2 projector": (lambda A: ((lambda U, s, Vh: jnp.outer(U[:, 0], Vh[0]))(*L.svd2(A)),), (2, 2)),
    "polar2": (lambda A: (L.polar2(A),), (2, 2)),
    "svd2x3 values": (lambda P: (L.svd2x3(P)[1],), (2, 3)),
    "svd2x3 right projector": (lambda P: ((lambda U, s, Vh: Vh.T @ Vh)(*L.svd2x3(P)),), (2, 3)),
    "eigh_sym2 values": (lambda M: (L.eigh_sym2(_sym(M))[0],), (2, 2)),
    "eigh_sym3 values": (lambda M: (L.eigh_sym3(_sym(M))[0],), (3, 3)),
    "eigh_sym3 projector": (lambda M: ((lambda w, V: jnp.outer(V[:, 0], V[:, 0]))(*L.eigh_sym3(_sym(M))),), (3, 3)),
    "sqrtm_psd2": (lambda A: (L.sqrtm_psd2(A @ A.T),), (2, 2)),
    "rank1_factor": (lambda x: (L.rank1_factor(jnp.outer(x, x)),), (3,)),
    # smooth at repeated values: the polar factor, the square root, the projector onto the
    # top-2 eigenspace (λ1 = λ2 > λ3), the sum of eigenvalues (the trace, even at a triple)
    "top-2 eigenspace projector": (lambda M: ((lambda w, V: V[:, :2] @ V[:, :2].T)(*L.eigh_sym3(M + M.T)),), (3, 3)),
    "eigenvalue sum": (lambda M: (jnp.sum(L.eigh_sym3(M + M.T)[0]),), (3, 3)),
    # finite at degenerate points
    "svd2 vectors": (lambda A: (jnp.sum(L.svd2(A)[0]) + jnp.sum(L.svd2(A)[2]),), (2, 2)),
    "svd2x3 right vectors": (lambda P: (jnp.sum(L.svd2x3(P)[2]),), (2, 3)),
    "eigh_sym3 vectors": (lambda M: (jnp.sum(L.eigh_sym3(M)[1]),), (3, 3)),
    "eigh_sym2 vectors": (lambda M: (jnp.sum(L.eigh_sym2(M)[1]),), (2, 2)),
    "polar2 sum": (lambda A: (jnp.sum(L.polar2(A)),), (2, 2)),
    "safe_norm": (lambda x: (L.safe_norm(x),), (3,)),
    "safe_sqrt": (lambda x: (L.safe_sqrt(x),), ()),
    # frozen: the identity, with the identity derivative
    "frozen square sum": (lambda v: (jnp.sum(L.frozen(v) ** 2),), (3,)),
    # the rank-2 approximation U S Vᵀ of the top-2 SVD (sign- and rotation-invariant)
    "top_svd": (lambda A: ((lambda o: (o[0] * o[1][None]) @ o[2].T)(top_svd(A, 2)),), TOP),
}


@functools.cache
def grads():
    fns = {k: f for k, (f, _) in GRAD_FUNS.items()}
    ex = {k: (np.ones(shape) + np.arange(int(np.prod(shape))).reshape(shape),) for k, (_, shape) in GRAD_FUNS.items()}
    return GradCheck(fns, ex)


# ----------------------------------------------------------------------------------
# multi_sum against jnp.sum

SUMS_B, SUMS_M = 5, 7


def _sum_columns(x, y):
    """Columns of the point axis: two depend on the batched ``x``, two only on the
    unbatched ``y`` (mixed batching under vmap)."""
    return [x, x * y, y * y, jnp.sin(y)]


def sums_multi(x, y):
    return jnp.stack(multi_sum(_sum_columns(x, y)))


def _sums_ref(x, y):
    return jnp.stack([jnp.sum(c, -1) for c in _sum_columns(x, y)])


def _sums_transforms(F, a, b, ta, tb):
    """Values and derivatives of ``F`` under vmap over ``a`` (``b`` unbatched): the value
    (batch axis first and last), jvp (a batched and an unbatched tangent), grad, jacfwd,
    a Hessian-vector product, and grad and jvp of a custom_jvp whose tangent is
    ``jax.jvp`` of ``F`` (reverse mode transposes that tangent)."""

    def loss(x, y):
        return jnp.sum(jnp.cos(F(x, y)))

    @jax.custom_jvp
    def outer(x, y):
        return jnp.sum(F(x, y) ** 2)

    @outer.defjvp
    def _outer_jvp(primals, tangents):
        value, tangent = jax.jvp(F, primals, tangents)
        return jnp.sum(value**2), jnp.sum(2 * value * tangent)

    grad = jax.grad(loss, (0, 1))
    return {
        "value": jax.vmap(F, (0, None))(a, b),
        "value axis 1": jax.vmap(F, (1, None))(a.T, b),
        "jvp": jax.vmap(lambda x, tx: jax.jvp(F, (x, b), (tx, tb)), (0, 0))(a, ta),
        "grad": jax.vmap(grad, (0, None))(a, b),
        "jacfwd": jax.vmap(jax.jacfwd(loss, (0, 1)), (0, None))(a, b),
        "hvp": jax.vmap(lambda x, tx: jax.jvp(grad, (x, b), (tx, tb))[1], (0, 0))(a, ta),
        "custom_jvp grad": jax.vmap(jax.grad(outer, (0, 1)), (0, None))(a, b),
        "custom_jvp jvp": jax.vmap(lambda x, tx: jax.jvp(outer, (x, b), (tx, tb)), (0, 0))(a, ta),
    }


def _sums_both(a, b, ta, tb):
    return {k: _sums_transforms(F, a, b, ta, tb) for k, F in (("multi", sums_multi), ("ref", _sums_ref))}


@functools.cache
def sums():
    """``(a (B, m), b (m,), ta, tb) -> {"multi": …, "ref": …}``: `_sums_transforms` of
    multi_sum and of jnp.sum, one program."""
    return Single(_sums_both)
