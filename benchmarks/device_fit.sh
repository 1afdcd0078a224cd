#!/usr/bin/env bash
# Refit the shipped Gaussians on the GPU, as one resumable device call:
#   source benchmarks/device_setup.sh && VRRT_COMMIT=<sha> bash benchmarks/device_fit.sh OUTDIR
# Each line of `fits` is one `benchmarks/fit_shipped.py` run into OUTDIR/<name>/ (checkpoint, fit JSON
# with held-out PSNR at 480², log). A fit whose JSON is already in OUTDIR, or kept on the machine in
# /tmp/vrrt-fit by an earlier call, is copied, not rerun; FIT_S (default 520) bounds the call: a fit
# starts only while its line's estimate (first field, seconds on an H100, data and evaluation included)
# still fits. FIT_ARGS is appended to every run (a CPU smoke test: tiny sizes and step counts).
# The Gaussian count stays at the shipped 2,000 for the robots' planning cost on a CPU; the rows with
# more are there to say what the count would buy.
set -uo pipefail
out=${1:?output folder}
budget=${FIT_S:-520}
keep=/tmp/vrrt-fit
mkdir -p "$out" "$keep"
common="--steps 3000 --size 192 --zoom 1,5 --poses 200 --views-per-pose 12 --eval-poses 8"
fits=(
  "150|fetch_g2000|--robots fetch --gaussians 2000 --time-budget 110"
  "130|ur5e_robotiq_g2000|--robots ur5e_robotiq --gaussians 2000 --time-budget 100"
  "130|panda_g2000|--robots panda --gaussians 2000 --time-budget 100"
  "150|fetch_g4000|--robots fetch --gaussians 4000 --time-budget 110"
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
  tail -n 2 "$out"/"$name"*/log.txt
done
echo "fit: $((SECONDS - t0)) s"
