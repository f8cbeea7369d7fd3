"""Numerics without LAPACK, shared by every procedure (imports nothing else of the package).

* `.linalg` — closed-form small linear algebra: 2×2 / 3×3 eigen- and singular-value
  decompositions, Cholesky in fixed loops, safe square roots, norms and divisions
  (public as [`jaxaffine.linalg`][]);
* `.top_svd` — the leading singular triplets of a tall matrix by subspace iteration;
* `.lists` — the scalar-list algebra the closed-form solvers are written in (nested
  lists of batch arrays, Python constants folded at trace time);
* `.poly` — real roots of small polynomials (companion-free);
* `.sums` — the weighted sums over points as one linear primitive;
* `.tolerances` — every threshold, a named function of the dtype.
"""
