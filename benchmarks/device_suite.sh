#!/usr/bin/env bash
# The GPU-only measurements of one short device session, each under its own
# time limit so one slow step cannot starve the rest:
#   1. the Pallas compositor's tests on the GPU (Triton-compiled kernels against the XLA compositor),
#   2. the rasterizer benchmark (XLA and Pallas compositors) against gsplat, whose
#      CUDA kernels compile on the CPUs (about 2 min) while step 1 runs,
#   3. MJX collision throughput.
#   source benchmarks/device_setup.sh && VRRT_COMMIT=<sha> bash benchmarks/device_suite.sh OUTDIR [PANDA_MODEL]
set -uo pipefail
out=${1:?output folder}; model=${2:-}
mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
python benchmarks/warm_gsplat.py > "$out/gsplat_warm.log" 2>&1 &
warm=$!
timeout ${PALLAS_TEST_S:-150} python -m pytest -q -o addopts="" -x -p no:cacheprovider tests/test_pallas_composite.py \
  > "$out/pallas_tests.log" 2>&1
echo "pallas tests: rc $?"; tail -5 "$out/pallas_tests.log"
wait $warm; tail -1 "$out/gsplat_warm.log"
timeout ${RASTER_S:-240} python benchmarks/bench_rasterizer.py ${model:+--model "$model"} --sizes 480,240 \
  --compositors xla,pallas --out "$out" 2>&1 | grep -v Warning | tail -16
timeout ${COLLISION_S:-150} python benchmarks/bench_collision.py --skip-conservativeness --batches 256,4096 \
  --min-time 0.5 --out "$out" --tag _throughput 2>&1 | grep -v Warning | tail -8
