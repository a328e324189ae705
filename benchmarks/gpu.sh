#!/usr/bin/env bash
# The GPU measurements of benchmarks/README.md, one step per call (each under 10 minutes on an H200).
# On a machine with JAX (CUDA) but no package access: put the wheels of mujoco, mujoco-mjx, optax,
# chex, matplotlib and their dependencies in .whl (`pip download --only-binary=:all: -d .whl ...`
# elsewhere, for the machine's Python), then:
#   bash benchmarks/gpu.sh soak      # issue-17 soak: 8 192 MJX trials × 3 scenarios, seed 424242
#   bash benchmarks/gpu.sh soak2     # the same at seed 7
#   bash benchmarks/gpu.sh maxforce  # --max-force 20, 2 048 rotational trials of seed 424242
#   bash benchmarks/gpu.sh soakp     # the soak with the shipped preset (its loop), seed 424242 (SEED=7: the second, SEEDS="424242 7" both;
#                                    # GAINS=FILE [LOOP=L]: another gains file and its loop)
#   bash benchmarks/gpu.sh tailtune  # the preset's version tuned-2026-12-25 by its recipe (docs/STUDIES.md §1.8):
#                                    # ~25 min on an H200, so resumable: rerun with the results directory kept
#   bash benchmarks/gpu.sh limits    # rotational soak with --limit-stop 0.05, paper gains and preset
#   bash benchmarks/gpu.sh speed     # `jaxident study` throughput and memory at the device's width; CASES=study3 or mjx: one case
#   bash benchmarks/gpu.sh heldout   # the shipped preset's held-out table on the MJX plant
#   bash benchmarks/gpu.sh sensors   # one vs two sensors on the MJX plant with the preset, 200 trials
#   bash benchmarks/gpu.sh coverage  # the calibration of Σ and the bounds on the MJX plant, 200 trials
# Results land in ${OUT:-results}/gpu-<step>/. Every step runs the plant's default observation
# model for the gains' loop (on MJX `robust`, and `paper-in-rotation` with the preset's loop
# `tracking` since 2026-12-23, docs/ALGORITHM.md §2.8) and joint-limit slow-down (0.05 on MJX with the
# safe and robust loops since 2026-12-20; `limits` names it explicitly, so its rows stay comparable
# with the soak before that); soak.json records both. SCENARIOS=a,b narrows the
# soak steps to those scenarios (to split a step over calls); OBS=M runs them with observation M
# (paper, robust or paper-in-rotation) instead of the default (docs/STUDIES.md §1.5, the
# simultaneous tails).
set -euo pipefail
step=${1:?step: soak, soak2, maxforce, soakp, tailtune, limits, speed, heldout, sensors or coverage}
out=${OUT:-results}/gpu-$step
mkdir -p "$out"
if ! python3 -c "import mujoco.mjx" 2>/dev/null; then
  [ -d .site/mujoco ] || python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir \
    --upgrade --target .site .whl/*.whl
  export PYTHONPATH=$PWD/.site:$PWD
fi
export PYTHONPATH=${PYTHONPATH:-$PWD}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/device.txt"
case $step in
  soak)
    # One scenario per call, each written to soak.json as it ends (a cut-off run keeps the rest).
    python3 -m benchmarks.soak --plant mjx --trials 8192 --chunk 8192 --seed 424242 \
      --scenarios "${SCENARIOS:-rotational,simultaneous,translational}" \
      ${OBS:+--observation "$OBS"} --out "$out/seed424242${OBS:+-$OBS}" 2>&1 | tee "$out/soak.log" ;;
  soak2)
    # A scenario takes 140-220 s on an H200 (the step's latency, not the width, bounds it):
    # two fit in one call.
    python3 -m benchmarks.soak --plant mjx --trials 8192 --chunk 8192 --seed 7 \
      --scenarios "${SCENARIOS:-rotational,simultaneous,translational}" \
      ${OBS:+--observation "$OBS"} --out "$out/seed7${OBS:+-$OBS}" 2>&1 | tee "$out/soak7.log" ;;
  maxforce)
    python3 -m benchmarks.soak --plant mjx --trials 2048 --chunk 2048 --seed 424242 \
      --max-force 20 --scenarios "${SCENARIOS:-rotational}" \
      --out "$out/maxforce20" 2>&1 | tee "$out/maxforce.log" ;;
  soakp)
    # SEEDS="424242 7": both seeds in one call (the second compiles from the first's cache).
    for seed in ${SEEDS:-${SEED:-424242}}; do
      python3 -m benchmarks.soak --plant mjx --trials 8192 --chunk 8192 --seed "$seed" \
        --gains "${GAINS:-tuned}" ${LOOP:+--loop "$LOOP"} --scenarios "${SCENARIOS:-rotational,simultaneous,translational}" \
        ${OBS:+--observation "$OBS"} --out "$out/preset$seed${OBS:+-$OBS}" 2>&1 | tee -a "$out/soakp${OBS:+-$OBS}.log"
    done ;;
  tailtune)
    # The preset's version tuned-2026-12-25 by its recipe (jaxident/studies/preset.py
    # VERSIONS; docs/STUDIES.md §1.8): its one tuning stage from tuned-2026-12-18, then
    # the analytic held-out table. Each step checkpoints, so a call cut off by its time
    # limit loses at most one step; the compilation cache lives beside the run, so a
    # resumed call keeping the results directory compiles less (64 s first step against
    # 148 s cold, H200). Three calls of 565 s ran the 30 steps; the report needs a fourth.
    export JAXIDENT_CACHE_DIR=${JAXIDENT_CACHE_DIR:-$out/jcache}
    python3 -m jaxident.studies.preset make --version tuned-2026-12-25 --out "$out/make" \
      2>&1 | tee -a "$out/tailtune.log" ;;
  limits)
    for gains in paper tuned; do
      python3 -m benchmarks.soak --plant mjx --trials 8192 --chunk 8192 --seed 424242 \
        --gains $gains --scenarios "${SCENARIOS:-rotational}" --limit-stop 0.05 \
        --out "$out/$gains" 2>&1 | tee "$out/limits-$gains.log"
    done ;;
  speed)
    python3 -m benchmarks.study_speed --trials 65536 --mjx-trials 16384 --cases "${CASES:-study3,mjx}" \
      --out "$out" 2>&1 | tee "$out/speed.log" ;;
  heldout)
    python3 -m jaxident.studies.preset heldout --plants mjx --initial-errors 0.15 \
      --out "$out/heldout_mjx" 2>&1 | tee "$out/heldout.log" ;;
  sensors)
    python3 -m jaxident.studies.sensors --plant mjx --gains tuned --trials 200 \
      --out "$out/sensors_mjx_tuned" 2>&1 | tee "$out/sensors.log" ;;
  coverage)
    python3 -m jaxident.studies.coverage --plant mjx --trials 200 --seed 1 \
      --out "$out/coverage_mjx" 2>&1 | tee "$out/coverage.log" ;;
  *) echo "unknown step $step" >&2; exit 2 ;;
esac
