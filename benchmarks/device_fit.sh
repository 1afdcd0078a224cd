#!/usr/bin/env bash
# Refit the shipped Gaussians on the GPU, as one resumable device call:
#   source benchmarks/device_setup.sh && VRRT_COMMIT=<sha> bash benchmarks/device_fit.sh OUTDIR
# Each line of `fits` is one `benchmarks/fit_shipped.py` run into OUTDIR/<name>/ (checkpoint, fit JSON
# with held-out PSNR at 480², log). A fit whose JSON is already in OUTDIR, or kept on the machine in
# /tmp/vrrt-fit by an earlier call, is copied, not rerun; FIT_S (default 520) bounds the call: a fit
# starts only while its line's estimate (first field, seconds on an H100, data and evaluation included)
# still fits. FIT_ARGS is appended to every run (a CPU smoke test: tiny sizes and step counts).
# The Gaussian count stays at the shipped 2,000 for the robots' planning cost on a CPU.
set -uo pipefail
out=${1:?output folder}
budget=${FIT_S:-520}
keep=/tmp/vrrt-fit
mkdir -p "$out" "$keep"
# Training images supersampled (4 x 4 samples a pixel, FitConfig's default since 2026-12-24) at the CPU
# demo's scale: 96² with focal x1-5 spans the 96² search and the 192² polish. The first GPU fits (192²,
# plain renders; benchmarks/results/fit_gpu_h100/) scored higher at 480² but lower at the demo's 192².
common="--steps 3000 --size 96 --zoom 1,5 --poses 200 --views-per-pose 12 --eval-poses 8 --supersample 4"
fits=(
  "90|fetch_aa96|--robots fetch --gaussians 2000 --time-budget 70"
  "90|ur5e_robotiq_aa96|--robots ur5e_robotiq --gaussians 2000 --time-budget 70"
  "90|panda_aa96|--robots panda --gaussians 2000 --time-budget 70"
)
t0=$SECONDS
for line in "${fits[@]}"; do
  est=${line%%|*}
  rest=${line#*|}
  name=${rest%%|*}
  args=${rest#*|}
  if ls "$out/$name"/fit_*.json >/dev/null 2>&1; then
    echo "fit: $name already in $out"; continue
  fi
  if ls "$keep/$name"/fit_*.json >/dev/null 2>&1; then
    echo "fit: $name kept from an earlier call"; cp -r "$keep/$name" "$out/"; continue
  fi
  left=$(( budget - (SECONDS - t0) ))
  if [ "$left" -lt "$est" ]; then
    echo "fit: stopped before $name ($left s left, it needs about $est s)"; break
  fi
  echo "fit: $name: $common $args ${FIT_ARGS:-}"
  mkdir -p "$keep/$name"
  # shellcheck disable=SC2086
  if timeout "$left" python benchmarks/fit_shipped.py --out "$keep/$name" $common $args ${FIT_ARGS:-} \
      > "$keep/$name/log.txt" 2>&1; then
    cp -r "$keep/$name" "$out/"
  else
    echo "fit: $name failed or ran out of time (rc $?)"; cp -r "$keep/$name" "$out/$name.failed"
    rm -rf "${keep:?}/$name"
  fi
  rm -f "$out/$name/log.txt"  # (the device returns at most 8 files: checkpoint and JSON only)
  tail -n 2 "$keep/$name/log.txt"
done
echo "fit: $((SECONDS - t0)) s"
