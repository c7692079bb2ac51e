#!/usr/bin/env bash
# Runs the GPU benchmark scripts on the device machine, each under its own time limit,
# and leaves their JSON under $OUT (bench/common.py writes there when OUT is set) with one
# combined log, $OUT/bench.log (the device tool returns at most 8 files).
# Usage (on the device machine, after the wheel-install line of shared/device/fetch-wheels.sh):
#   bash bench/run_gpu.sh SECONDS_PER_SCRIPT "script [args]" ["script [args]" ...]
# For mdpax (bench_layouts.py, bench_scale.py), install every wheel but orbax-0.1.7: it shadows
# the image's orbax-checkpoint and imports jax.experimental.gda_serialization, which JAX 0.11
# removed (use $(ls .whl/*.whl | grep -v orbax) in that line; on the H200 image, 2026-12-15,
# mdpax then imported with the image's orbax-checkpoint 0.12.4).
set -u
limit=$1; shift
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total,clocks.max.memory --format=csv | tee -a "$OUT/bench.log"
for script in "$@"; do
  echo "== $script (limit ${limit}s) =="
  start=$(date +%s)
  # "script [args]" splits into the script and its arguments as a shell line does, so a
  # quoted argument ('policy chain') stays one word.
  eval "timeout $limit python3 bench/$script" > /tmp/bench-one.log 2>&1
  status=$?
  { echo "== $script: exit $status after $(( $(date +%s) - start ))s"; cat /tmp/bench-one.log; } >> "$OUT/bench.log"
  echo "exit $status after $(( $(date +%s) - start ))s"
  tail -n 12 /tmp/bench-one.log
done
