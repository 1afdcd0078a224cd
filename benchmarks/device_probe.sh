#!/usr/bin/env bash
# Second device step: where the Pallas compositor breaks on the GPU
# (benchmarks/pallas_probe.py, CPU-bound compiles) beside the MJX collision
# throughput, then the Pallas tests if both kernels ran, then planner speed at 240².
#   source benchmarks/device_setup.sh && VRRT_COMMIT=<sha> bash benchmarks/device_probe.sh OUTDIR
set -uo pipefail
out=${1:?output folder}
mkdir -p "$out"
timeout ${COLLISION_S:-230} python benchmarks/bench_collision.py --skip-conservativeness --batches 256,4096 \
  --min-time 0.5 --out "$out" --tag _throughput > "$out/collision.log" 2>&1 &
coll=$!
timeout ${PROBE_S:-330} python benchmarks/pallas_probe.py --timeout 45 2>&1 | tee "$out/probe.log"
wait $coll; grep -v Warning "$out/collision.log" | tail -9
if grep -q "backward_default: ok" "$out/probe.log"; then
  timeout ${PALLAS_TEST_S:-120} python -m pytest -q -o addopts="" -p no:cacheprovider tests/test_pallas_composite.py \
    > "$out/pallas_tests.log" 2>&1
  echo "pallas tests: rc $?"; tail -4 "$out/pallas_tests.log"
fi
timeout ${PLANNER_S:-130} python benchmarks/bench_planner.py --sizes 240 --batches 1,8,32 --iterations 20 \
  --time-limit ${PLANNER_LIMIT_S:-80} --out "$out" 2>&1 | grep -v Warning | tail -14
