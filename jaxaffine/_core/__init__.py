"""The shared core: what every paper's procedures use.

* `.results` — the enumerated result codes ([`jaxaffine.RESULTS`][]);
* `.check` — trace-time argument checks and the argument annotations;
* `.jit` — `public`, the compiled public entry points and their ``throw=``;
* `.rotations` — SO(3) and SO(2) maps (exponential, logarithm, Cayley, completion);
* `.cameras` — the camera modules, [`camera_for`][jaxaffine.camera_for] and the local
  parameterization used by the refinements;
* `.lm` — a small Levenberg–Marquardt driver with result codes.

Imports only `jaxaffine._numerics`.
"""
