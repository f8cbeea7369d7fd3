"""The shared core: what every paper's procedures use.

* :mod:`.results` — the enumerated result codes (:data:`jaxaffine.RESULTS`);
* :mod:`.check` — trace-time argument checks and the argument annotations;
* :mod:`.jit` — :func:`public`, the compiled public entry points and their ``throw=``;
* :mod:`.rotations` — SO(3) and SO(2) maps (exponential, logarithm, Cayley, completion);
* :mod:`.cameras` — the camera modules, :func:`camera_for` and the local
  parameterization used by the refinements;
* :mod:`.lm` — a small Levenberg–Marquardt driver with result codes.

Imports only :mod:`jaxaffine._numerics`.
"""
