#!/usr/bin/env bash
# The GPU runs still owed to the fidelity issue, in order, as one resumable device call:
#   source benchmarks/device_setup.sh && VRRT_COMMIT=<sha> bash benchmarks/device_queue.sh OUTDIR
# Each step is a benchmarks/device_tab1.sh invocation. A step whose tasks are all in its results file
# (committed, or kept on the machine by an earlier call) finishes at once, so repeating the same call
# walks down the list; copy OUTDIR's files into benchmarks/results/runs/ after each call.
# QUEUE_S (default 500) bounds the call: a step starts a new batch only while the estimated time of one
# batch and its compilation (the first field of its line, seconds on an H100) still fits; FROM=N starts
# at step N. A step with nothing left to run costs the start of one `vrrt bench run` (about 15 s).
set -uo pipefail
out=${1:?output folder}
budget=${QUEUE_S:-500}
off="stop_tolerance=-1 max_iterations=800"  # the rule off: every stop rule can be replayed on the records
steps=(
  # the planning size: vRRT on the 15 tuning tasks at 480², against the committed 240² run of the same tasks
  "420|DATASET=benchmarks/data/tune_{robot} ROBOTS=panda SIZE=480 TAG=_tune_off METHODS=vrrt PER_BIN=3 BATCH=15 SET='$off config.render_chunk=16'"
  # one problem at a time (the time per problem without a batch to amortise it over)
  "120|ROBOTS=panda,fetch TAG=_single METHODS=vrrt PER_BIN=1 BATCH=1 SET='$off'"
  # Tab. 1: the bare UR5e's last bin, then the UR5e with its gripper
  "250|ROBOTS=ur5e TAG=_off METHODS=dr_robot,vrrt PER_BIN=20 BATCH=20 SET='$off'"
  "200|ROBOTS=ur5e_robotiq TAG=_off METHODS=dr_robot,vrrt PER_BIN=20 BATCH=16 SET='$off'"
  # Tab. 2 (pose tasks, no obstacles)
  "200|KIND=pose ROBOTS=panda,fetch,ur5e,ur5e_robotiq TAG=_off METHODS=dr_robot,vrrt PER_BIN=20 BATCH=16 SET='$off'"
  # our extension rows: the polish at twice the size, and the joint jumps on Fetch
  "230|ROBOTS=panda,fetch TAG=_off METHODS=vrrt_polish2x PER_BIN=20 BATCH=16 SET='$off'"
  "200|ROBOTS=fetch TAG=_off METHODS=vrrt_jumps PER_BIN=20 BATCH=16 SET='$off'"
  # the remaining Tab. 1 baselines
  "200|ROBOTS=panda,fetch,ur5e,ur5e_robotiq TAG=_off METHODS=prof_robot,dr_robot_rrt_star PER_BIN=20 BATCH=16 SET='$off'"
  # the tuning run grown to 30 tasks, with the joint jumps beside it, and the last 4 Panda report tasks
  # of the jumps: the committed files were made with the one-chunk shortcut, so they resume with it
  "300|DATASET=benchmarks/data/tune_{robot} ROBOTS=panda TAG=_tune_off METHODS=vrrt PER_BIN=6 BATCH=15 SET='stop_tolerance=-1 max_iterations=1200 config.capacity=49152 config.shortcut_chunks=1'"
  "200|DATASET=benchmarks/data/tune_{robot} ROBOTS=panda TAG=_tune_jumps METHODS=vrrt_jumps PER_BIN=6 BATCH=15 SET='$off config.shortcut_chunks=1'"
  "200|ROBOTS=panda TAG=_off METHODS=vrrt_jumps PER_BIN=20 BATCH=16 SET='$off config.shortcut_chunks=1'"
  # the Panda paths with the 16-chunk shortcut, in a file of their own
  "200|ROBOTS=panda TAG=_off_sc16 METHODS=vrrt,vrrt_jumps PER_BIN=20 BATCH=16 SET='$off'"
)
t0=$SECONDS
n=0
for step in "${steps[@]}"; do
  n=$((n + 1))
  [ "$n" -lt "${FROM:-1}" ] && continue
  batch_s=${step%%|*}
  vars=${step#*|}
  run_s=$(( budget - (SECONDS - t0) - batch_s ))
  if [ "$run_s" -lt 1 ]; then
    echo "queue: stopped before step $n (the call's time is spent)"
    break
  fi
  echo "queue: step $n, at most $run_s s of new batches: $vars"
  eval "$vars RUN_S=$run_s bash benchmarks/device_tab1.sh \"\$out\""
done
echo "queue: $((SECONDS - t0)) s"
