"""Numerics without LAPACK, shared by every procedure (imports nothing else of the package).

* :mod:`.linalg` — closed-form small linear algebra: 2×2 / 3×3 eigen- and singular-value
  decompositions, Cholesky in fixed loops, safe square roots, norms and divisions
  (public as :mod:`jaxaffine.linalg`);
* :mod:`.top_svd` — the leading singular triplets of a tall matrix by subspace iteration;
* :mod:`.lists` — the scalar-list algebra the closed-form solvers are written in (nested
  lists of batch arrays, Python constants folded at trace time);
* :mod:`.poly` — real roots of small polynomials (companion-free);
* :mod:`.sums` — the weighted sums over points as one linear primitive.
"""
