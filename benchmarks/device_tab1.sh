#!/usr/bin/env bash
# Resume the committed Tab. 1 / Tab. 2 runs on a GPU within one device call (under 10 min).
#   source benchmarks/device_setup.sh && VRRT_COMMIT=<sha> bash benchmarks/device_tab1.sh OUTDIR
# Environment:
#   ROBOTS    comma-separated robots (default panda)
#   KIND      motion (Tab. 1, default) or pose (Tab. 2)
#   METHODS   default table1 or table2 by KIND
#   SIZE      image size (240)
#   PER_BIN   tasks per bin (20)
#   BATCH     problems per vmapped call (32)
#   RUN_S     seconds after which no new batch starts (360)
#   DATASET   dataset folder, {robot} replaced (default benchmarks/data/bench_{robot})
#   TAG       suffix of the results file name (default none)
#   SET       space-separated KEY=VALUE overrides passed as --set (default none)
# Each results file benchmarks/results/runs/tab{1,2}_<robot>_<size><tag>.jsonl is copied to OUTDIR
# (unless an earlier invocation in the same call already put it there) and resumed there
# (finished tasks are skipped), so fetch OUTDIR's files back over the committed ones.
# Compilations go to a persistent cache, so a second call on the same warm machine skips them, and
# every results file is also kept in $KEEP (default /tmp/vrrt-runs, on the machine): a later call on
# the same warm machine resumes the longer of that copy and the committed one.
set -uo pipefail
out=${1:?output folder}
keep=${KEEP:-/tmp/vrrt-runs}
mkdir -p "$out" "$keep"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/vrrt-jax-cache}
size=${SIZE:-240}
kind=${KIND:-motion}
case $kind in
  motion) table=tab1 methods=${METHODS:-table1} ;;
  pose) table=tab2 methods=${METHODS:-table2} ;;
  *) echo "KIND must be motion or pose, not $kind" >&2; exit 2 ;;
esac
sets=()
for s in ${SET:-}; do sets+=(--set "$s"); done
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
for robot in $(echo "${ROBOTS:-panda}" | tr , ' '); do
  name=${table}_${robot}_${size}${TAG:-}
  dataset=${DATASET:-benchmarks/data/bench_\{robot\}}
  dataset=${dataset//\{robot\}/$robot}
  if [ ! -f "$out/$name.jsonl" ]; then  # resume the longer of the machine's copy and the committed one
    src=benchmarks/results/runs
    lines() { [ -f "$1/$name.jsonl" ] && wc -l < "$1/$name.jsonl" || echo 0; }
    [ "$(lines "$keep")" -gt "$(lines "$src")" ] && src=$keep
    for ext in jsonl meta.json; do
      [ -f "$src/$name.$ext" ] && cp "$src/$name.$ext" "$out/" && chmod u+w "$out/$name.$ext"
    done
  fi
  timeout $(( ${RUN_S:-360} + 200 )) python -m vrrt_jax.cli bench run --dataset "$dataset" \
    --kind "$kind" --out "$out/$name.jsonl" --methods "$methods" --per-bin "${PER_BIN:-20}" --size "$size" \
    --problems-per-batch "${BATCH:-32}" --time-limit "${RUN_S:-360}" --quiet --json "${sets[@]}" 2>&1 \
    | grep -v "Warning\|^[WI][0-9]" | tail -c 1500
  for ext in jsonl meta.json; do
    [ -f "$out/$name.$ext" ] && cp "$out/$name.$ext" "$keep/"
  done
done
