#!/usr/bin/env bash
# The GPU measurements of one short device session, each step under its own
# time limit so one slow step cannot starve the rest (the whole fits in 10 min):
#   1. beside each other: gsplat's CUDA kernels compile on the CPUs (about 2 min),
#      MJX collision throughput, and benchmarks/pallas_probe.py (each construct
#      and kernel of the Pallas compositor in its own process, against interpret mode);
#   2. if the Pallas rasterizer's gradient matched the XLA one: its tests on the GPU;
#   3. the rasterizer benchmark against gsplat (XLA, and Pallas if step 1 passed);
#   4. planner speed at 240² with the faster compositor that works.
#   source benchmarks/device_setup.sh && VRRT_COMMIT=<sha> bash benchmarks/device_suite.sh OUTDIR [PANDA_MODEL]
set -uo pipefail
out=${1:?output folder}; model=${2:-}
mkdir -p "$out"; logs=$(mktemp -d)
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
python benchmarks/warm_gsplat.py > "$logs/gsplat_warm.log" 2>&1 &
warm=$!
timeout ${COLLISION_S:-230} python benchmarks/bench_collision.py --skip-conservativeness --batches 256,4096 \
  --min-time 0.5 --out "$out" --tag _throughput > "$logs/collision.log" 2>&1 &
coll=$!
timeout ${PROBE_S:-250} python benchmarks/pallas_probe.py --timeout 40 2>&1 | tee "$logs/probe.log"
compositors=xla
if grep -q "rasterize_grad_vmap: ok" "$logs/probe.log"; then
  compositors=xla,pallas
  timeout ${PALLAS_TEST_S:-100} python -m pytest -q -o addopts="" -p no:cacheprovider tests/test_pallas_composite.py \
    > "$out/pallas_tests.log" 2>&1
  echo "pallas tests: rc $?"; tail -4 "$out/pallas_tests.log"
fi
wait $coll; grep -v Warning "$logs/collision.log" | tail -9
wait $warm; tail -1 "$logs/gsplat_warm.log"
timeout ${RASTER_S:-140} python benchmarks/bench_rasterizer.py ${model:+--model "$model"} --sizes 480,240 \
  --compositors $compositors --out "$out" 2>&1 | grep -v Warning | tail -16
planner=${compositors##*,}
timeout ${PLANNER_S:-100} python benchmarks/bench_planner.py --sizes 240 --batches 1,8,32 --iterations 20 \
  --compositor $planner --time-limit ${PLANNER_LIMIT_S:-60} --out "$out" 2>&1 | grep -v Warning | tail -14
