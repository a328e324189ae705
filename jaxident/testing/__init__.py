"""Independent references the tests compare jaxident with (as MJX and optax keep theirs).

- `numpy_ref`: the algorithm of docs/ALGORITHM.md in float64 NumPy, written
  from the paper's equations, not from the JAX code.
- `mujoco_c`: the MJX plant on the MuJoCo C engine, driven by `numpy_ref`'s
  controller (`LoopPlant`, `BatchPlant`, `run_loop`, `run_batch`).
- `finite_differences`: central differences of a loss, the reference for
  every gradient check.

Importing this package imports neither module; ``mujoco_c`` needs MuJoCo.
"""
