#!/usr/bin/env bash
# The CPU demo's tuning runs on the device machine's CPU cores, as one resumable device call:
#   source benchmarks/device_setup.sh && VRRT_COMMIT=<sha> bash benchmarks/device_demo_tune.sh OUTDIR
# `vrrt demo` is the CPU path, so its settings are chosen on CPU runs; the device machine has 16 cores
# where this one has 2. Each slice (robot, seeds) is one `benchmarks/demo_rate.py` process with JAX on
# the CPU (JAX_PLATFORMS=cpu), pinned to CORES_PER cores by taskset, WORKERS at a time, each run with
# restarts 2 (every tree recorded, so 0, 1 and 2 restarts are scored on the same runs). Slices whose
# results file holds all its seeds, in OUTDIR or kept on the machine in /tmp/vrrt-tune by an earlier
# call, are not rerun; a slice cut off by TUNE_S (default 540) keeps its finished runs, and the next
# call reruns only its missing seeds. OUTDIR gets one archive, tune.tar.gz, of every slice's JSON and
# markdown (the device returns at most 8 files); join them here with `demo_rate.py --merge`.
# SLICES overrides the list ("robot:first-last[:variant] ..."; a variant is a name for extra demo_rate
# arguments, below, and part of the results file's name); DEMO_ARGS is appended to every run (a CPU
# smoke test: --set max_iterations=4). BENCH=refine_sweep runs benchmarks/refine_sweep.py instead of
# demo_rate.py (polish variants on one search tree per seed; its variants: "moves2", below).
set -uo pipefail
out=${1:?output folder}
budget=${TUNE_S:-540}
workers=${WORKERS:-8}
per=${CORES_PER:-2}
keep=/tmp/vrrt-tune
mkdir -p "$out" "$keep"
# Tuning seeds only: the README reports seeds 0-19 (Panda, Fetch) and 0-9 (ur5e_robotiq, ur5e).
# Owed after 2026-12-24 (the 2-core CPU ran one and two cameras on Panda 40-49, Fetch 40-59 and
# ur5e_robotiq 20-29): the same comparison on more tuning seeds, paired, five seeds a slice.
owed=()
for first in 30 35; do owed+=("ur5e_robotiq:$first-$((first + 4)):views1" "ur5e_robotiq:$first-$((first + 4)):views2"); done
for first in 50 55 60 65 70 75; do
  owed+=("panda:$first-$((first + 4)):views1" "panda:$first-$((first + 4)):views2")
  [ "$first" -ge 60 ] && owed+=("fetch:$first-$((first + 4)):views1" "fetch:$first-$((first + 4)):views2")
done
slices=(${SLICES:-${owed[@]}})
declare -A variant_args=(
  [views1]="--views 1"  # one goal camera
  [views2]="--views 2"  # the default camera and one turned 90 degrees (demo.demo_cameras)
  [moves2]="--views 2 --sweeps 32 --min-moves 0,0.25"  # refine_sweep: a second descent after any sweep move, or >0.25 rad
)
bench=${BENCH:-demo_rate}
case $bench in
  demo_rate) bench_args="--restarts 2" ;;
  refine_sweep) bench_args="" ;;
  *) echo "tune: unknown BENCH $bench"; exit 2 ;;
esac
ncores=$(nproc)
# The cores' layout (hyperthreads share a physical core: a 2-core slot may be one physical core).
lscpu 2>/dev/null | grep -E '^(Model name|Thread|Core|Socket|NUMA node\(s\))' | sed 's/^/tune: /'
t0=$SECONDS

missing_seeds() {  # seeds of slice $2 ($1: robot) in no results file $3* yet, comma-separated
  python3 - "$1" "$2" "$3" <<'EOF'
import glob, json, sys
robot, seeds, stem = sys.argv[1:]
a, b = (int(x) for x in seeds.split("-"))
done = set()
for path in glob.glob(stem + "*.json"):
    f = json.load(open(path))
    done |= {r["seed"] for r in f.get("runs", f.get("rows", [])) if r["robot"] == robot}
print(",".join(str(s) for s in range(a, b + 1) if s not in done))
EOF
}

slot_pid=()  # the worker running on each group of cores (group i: cores i*per .. i*per+per-1)
slots=$(( ncores / per < workers ? ncores / per : workers ))
for slice in "${slices[@]}"; do
  IFS=: read -r robot seeds variant <<< "$slice"
  extra=""
  if [ -n "$variant" ]; then
    extra=${variant_args[$variant]:-}
    [ -n "$extra" ] || { echo "tune: unknown variant $variant in $slice"; continue; }
  fi
  tag="_tune_${robot}_${seeds}${variant:+_$variant}"
  todo=$(missing_seeds "$robot" "$seeds" "$keep/${bench}_cpu${tag}")
  if [ -z "$todo" ]; then
    echo "tune: $slice done"; continue
  fi
  # a slice cut off by an earlier call goes on in a file of its own: _part2, _part3, ...
  n=$(ls "$keep"/"${bench}"_cpu"${tag}"*.json 2>/dev/null | wc -l)
  suffix=""
  [ "$n" -gt 0 ] && suffix=_part$((n + 1))
  if [ $(( budget - (SECONDS - t0) )) -lt 120 ]; then
    echo "tune: stopped before $slice (the call's time is spent)"; break
  fi
  # wait for a free group of cores
  slot=-1
  while [ "$slot" -lt 0 ]; do
    for ((i = 0; i < slots; i++)); do
      pid=${slot_pid[$i]:-}
      if [ -z "$pid" ] || ! kill -0 "$pid" 2>/dev/null; then slot=$i; break; fi
    done
    [ "$slot" -lt 0 ] && sleep 2
  done
  cores="$(( slot * per ))-$(( slot * per + per - 1 ))"
  left=$(( budget - (SECONDS - t0) ))
  echo "tune: $slice seeds $todo on cores $cores ($left s left)"
  # shellcheck disable=SC2086
  JAX_PLATFORMS=cpu timeout "$left" taskset -c "$cores" python "benchmarks/$bench.py" --robots "$robot" \
    --seeds "$todo" $bench_args --out "$keep" --tag "${tag}${suffix}" $extra ${DEMO_ARGS:-} \
    > "$keep/log${tag}${suffix}.txt" 2>&1 &
  slot_pid[$slot]=$!
done
wait
for f in "$keep"/log_*.txt; do [ -f "$f" ] && { echo "== $f"; grep -E "seed [0-9]+|Error|error:" "$f" | tail -n 12; }; done
tar -C "$keep" -czf "$out/tune.tar.gz" $(cd "$keep" && ls "${bench}"_cpu_tune_* log_* 2>/dev/null)
echo "tune: $((SECONDS - t0)) s"
