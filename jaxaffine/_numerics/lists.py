"""The scalar-list algebra the closed-form solvers and their derivatives are written in.

Layout: a *vector* is a Python list of entries, a *matrix* a list of rows (``A[i][j]``
is row ``i``, column ``j``), and a matrix of matrices or a pair of solutions is a list of
those again. An entry is either a batch array (every entry of one problem has the same
shape, the batch shape; under ``vmap`` a 0-d array) or a Python ``int`` / ``float``
constant. Working on entries instead of on ``(..., n, n)`` arrays lets XLA fuse a whole
solver into a few elementwise loops: there is no small ``dot_general``, and no slicing
of stacked arrays (whose transpose in reverse mode is a pad per entry).

Constants fold at trace time: `l_mul` by 0 gives the constant 0, by 1 or -1 the
other factor (negated), and `l_add` drops zero terms, so the known structure of
a matrix (the zeros and ones of ``[I d]`` for ``d = 0``, of the moments of points on
``z = 0``) costs nothing in the compiled program. Sums run left to right over the inner
index, the order of the written-out expression ``a₀b₀ + a₁b₁ + …``.

The names carry the prefix ``l_`` (for *lists*), so that they do not collide with the
array routines of `.linalg` (``linalg.mm`` multiplies arrays, `l_matmul`
nested lists). `.linalg`'s ``*_lists`` / ``*_parts`` routines and ``cross3`` take
and return this layout too.

This module imports nothing of the package.
"""

import jax.numpy as jnp

# ----------------------------------------------------------------------------------
# entries, with trace-time folding of Python 0 / 1 / -1


def l_is_const(x) -> bool:
    """Whether the entry ``x`` is a Python constant (folded at trace time).

    **Arguments:**

    - `x`: an entry (a batch array or a Python number).

    **Returns:**

    ``True`` for a Python ``int`` or ``float``.
    """
    return isinstance(x, (int, float))


def l_mul(a, b):
    """The product of two entries, folding a constant factor 0, 1 or -1.

    **Arguments:**

    - `a`, `b`: entries.

    **Returns:**

    ``a * b``; the constant ``0.0`` if either is the constant 0, the other factor
    (negated) if one is the constant 1 (-1).
    """
    if l_is_const(a) and l_is_const(b):
        return a * b
    if l_is_const(a):
        a, b = b, a
    if l_is_const(b):
        if b == 0:
            return 0.0
        if b == 1:
            return a
        if b == -1:
            return -a
    return a * b


def l_add(*xs):
    """The sum of entries, left to right, dropping constant zeros.

    **Arguments:**

    - `*xs`: entries.

    **Returns:**

    ``xs[0] + xs[1] + …`` without its constant-zero terms (the constant ``0.0`` if
    nothing is left).
    """
    out = 0.0
    for x in xs:
        if l_is_const(x) and x == 0:
            continue
        out = x if (l_is_const(out) and out == 0) else out + x
    return out


def l_neg(a):
    """``-a`` (`l_mul` by -1).

    **Arguments:**

    - `a`: an entry.

    **Returns:**

    The negated entry.
    """
    return l_mul(a, -1.0)


def l_sub(a, b):
    """``a - b``, as ``a + (-b)`` with constant zeros dropped.

    **Arguments:**

    - `a`, `b`: entries.

    **Returns:**

    The difference.
    """
    return l_add(a, l_neg(b))


def l_recip(x, like):
    """``1 / x``, and 0 where ``x == 0``.

    **Arguments:**

    - `x`: a batch array.
    - `like`: a batch array whose shape and dtype the zeros take.

    **Returns:**

    The guarded reciprocal (finite value and derivative where ``x == 0``).
    """
    nz = x != 0
    return jnp.where(nz, 1 / jnp.where(nz, x, 1), jnp.zeros_like(like))


# ----------------------------------------------------------------------------------
# vectors and matrices


def l_dot(a, b):
    """``Σ_k a_k b_k`` of two vectors.

    **Arguments:**

    - `a`, `b`: vectors (lists of entries) of one length.

    **Returns:**

    The inner product (an entry).
    """
    return l_add(*[l_mul(x, y) for x, y in zip(a, b)])


def l_inner(A, B):
    """``Σ_ij A_ij B_ij``, the Frobenius inner product, row by row.

    **Arguments:**

    - `A`, `B`: matrices (nested lists) of one shape.

    **Returns:**

    The inner product (an entry).
    """
    return l_add(*[l_mul(x, y) for ra, rb in zip(A, B) for x, y in zip(ra, rb)])


def l_matvec(A, v):
    """``A v``.

    **Arguments:**

    - `A`: an (r, c) matrix (nested lists).
    - `v`: a vector of length c.

    **Returns:**

    The vector of length r.
    """
    return [l_add(*[l_mul(A[i][k], v[k]) for k in range(len(v))]) for i in range(len(A))]


def l_matmul(A, B):
    """``A B``.

    **Arguments:**

    - `A`: an (r, n) matrix (nested lists).
    - `B`: an (n, c) matrix.

    **Returns:**

    The (r, c) product.
    """
    return [[l_add(*[l_mul(A[i][k], B[k][j]) for k in range(len(B))]) for j in range(len(B[0]))] for i in range(len(A))]


def l_outer(a, b):
    """``a bᵀ``.

    **Arguments:**

    - `a`, `b`: vectors.

    **Returns:**

    The (len a, len b) matrix.
    """
    return [[l_mul(x, y) for y in b] for x in a]


def l_transpose(A):
    """``Aᵀ``.

    **Arguments:**

    - `A`: an (r, c) matrix (nested lists).

    **Returns:**

    The (c, r) matrix (the same entries, no computation).
    """
    return [[A[j][i] for j in range(len(A))] for i in range(len(A[0]))]


def l_trace(A):
    """``tr A``.

    **Arguments:**

    - `A`: a square matrix (nested lists).

    **Returns:**

    The sum of its diagonal (an entry).
    """
    return l_add(*[A[i][i] for i in range(len(A))])


def l_axial(A):
    """``ax(A) = (A₃₂ - A₂₃, A₁₃ - A₃₁, A₂₁ - A₁₂)``, so that ``<A, [v]×> = v · ax(A)``.

    **Arguments:**

    - `A`: a 3×3 matrix (nested lists).

    **Returns:**

    The vector ``ax(A)`` (twice the axial vector of the antisymmetric part of ``A``).
    """
    return [l_sub(A[2][1], A[1][2]), l_sub(A[0][2], A[2][0]), l_sub(A[1][0], A[0][1])]


def l_hat(v):
    """``[v]×``, the cross-product matrix (``[v]× u = v × u``).

    **Arguments:**

    - `v`: a vector of length 3.

    **Returns:**

    The antisymmetric 3×3 matrix, with constant zeros on its diagonal.
    """
    return [[0.0, l_neg(v[2]), v[1]], [v[2], 0.0, l_neg(v[0])], [l_neg(v[1]), v[0], 0.0]]


def l_eye(n: int):
    """The identity, of constants.

    **Arguments:**

    - `n`: the size.

    **Returns:**

    The n×n identity as nested lists of Python ``1.0`` and ``0.0``.
    """
    return [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]


def l_lincomb(*terms):
    """``Σ_k c_k A_k``, entry by entry.

    **Arguments:**

    - `*terms`: pairs ``(c_k, A_k)`` of an entry and a matrix (nested lists), all
      matrices of one shape.

    **Returns:**

    The linear combination (a matrix of that shape).
    """
    rows, cols = len(terms[0][1]), len(terms[0][1][0])
    return [[l_add(*[l_mul(c, A[i][j]) for c, A in terms]) for j in range(cols)] for i in range(rows)]


def l_det3(A):
    """``det A`` of a 3×3 matrix by cofactor expansion along the first row.

    **Arguments:**

    - `A`: a 3×3 matrix (nested lists of batch arrays).

    **Returns:**

    The determinant (a batch array).
    """
    return (
        A[0][0] * (A[1][1] * A[2][2] - A[1][2] * A[2][1])
        - A[0][1] * (A[1][0] * A[2][2] - A[1][2] * A[2][0])
        + A[0][2] * (A[1][0] * A[2][1] - A[1][1] * A[2][0])
    )


def l_adj_sym3(S):
    """Adjugate and determinant of a symmetric 3×3 matrix.

    **Arguments:**

    - `S`: a symmetric 3×3 matrix (nested lists of batch arrays; its upper triangle is
      read).

    **Returns:**

    ``(adj S, det S)``: the symmetric adjugate (nested lists, ``S adj S = det S · I``)
    and the determinant.
    """
    a, b, c = S[0][0], S[0][1], S[0][2]
    d, e, f = S[1][1], S[1][2], S[2][2]
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    return [[A, B, C], [B, D, E], [C, E, F]], a * A + b * B + c * C


def l_sym_from_upper(u, k: int):
    """A symmetric matrix from its upper triangle.

    **Arguments:**

    - `u`: the ``k (k + 1) / 2`` entries of the upper triangle, row-major
      (``(0, 0), (0, 1), …, (0, k-1), (1, 1), …``).
    - `k`: the size.

    **Returns:**

    The k×k matrix (nested lists; ``A[i][j]`` and ``A[j][i]`` are the same entry).
    """
    idx, n = {}, 0
    for i in range(k):
        for j in range(i, k):
            idx[i, j] = idx[j, i] = n
            n += 1
    return [[u[idx[i, j]] for j in range(k)] for i in range(k)]


# ----------------------------------------------------------------------------------
# arrays <-> lists


def l_from_array(A):
    """The entries of an array, by indexing.

    **Arguments:**

    - `A`: an array (..., r, c).

    **Returns:**

    The (r, c) matrix (nested lists) of its (...)-shaped entries ``A[..., i, j]``.
    """
    return [[A[..., i, j] for j in range(A.shape[-1])] for i in range(A.shape[-2])]


def l_from_array_split(A):
    """The entries of an array, by ``jnp.split``.

    Same value as `l_from_array`; the transpose of a split is one concatenation,
    that of indexing a pad per entry, so this is the form to use where a reverse-mode
    derivative flows back into ``A``.

    **Arguments:**

    - `A`: an array (..., r, c).

    **Returns:**

    The (r, c) matrix (nested lists) of its (...)-shaped entries.
    """
    rows = jnp.split(A, A.shape[-2], axis=-2)
    return [[e[..., 0, 0] for e in jnp.split(r, A.shape[-1], axis=-1)] for r in rows]


def l_as_array(x, like):
    """An entry as a batch array.

    **Arguments:**

    - `x`: an entry.
    - `like`: a batch array (its shape and dtype).

    **Returns:**

    ``x`` itself if it is an array, a Python constant broadcast to ``like``'s shape
    and dtype otherwise.
    """
    return jnp.broadcast_to(jnp.asarray(x, like.dtype), like.shape) if l_is_const(x) else x


def l_to_array(A, like=None):
    """A matrix as an array, by nested stacks.

    **Arguments:**

    - `A`: an (r, c) matrix (nested lists).
    - `like`: a batch array for the constant entries (`l_as_array`); may be
      omitted when every entry is an array.

    **Returns:**

    The array (..., r, c).
    """
    if like is not None:
        A = [[l_as_array(x, like) for x in row] for row in A]
    return jnp.stack([jnp.stack(row, -1) for row in A], -2)


def l_to_array_flat(A):
    """A matrix as an array, by one stack and a reshape (one kernel, where nested stacks
    are one per row and one more).

    **Arguments:**

    - `A`: an (r, c) matrix (nested lists of batch arrays of one shape, no constants).

    **Returns:**

    The array (..., r, c).
    """
    flat = jnp.stack([x for r in A for x in r], axis=-1)
    return flat.reshape(flat.shape[:-1] + (len(A), len(A[0])))


def l_cross(a, b):
    """``a × b`` of two 3-vectors, with constants folded (`l_mul`).

    **Arguments:**

    - `a`, `b`: vectors of 3 entries.

    **Returns:**

    The cross product (a vector of 3 entries).
    """
    return [
        l_sub(l_mul(a[1], b[2]), l_mul(a[2], b[1])),
        l_sub(l_mul(a[2], b[0]), l_mul(a[0], b[2])),
        l_sub(l_mul(a[0], b[1]), l_mul(a[1], b[0])),
    ]
