#!/usr/bin/env bash
# The closed-loop results of docs/benchmarks/closed-loop.md (issue 15): seeds 0-49 (sweeps, ablation cells, the
# motion families and the stereo row: 20 episodes from seed 0), latency auto, 2 worker processes. Each command resumes
# from its JSONL
# stream, so the suite can be stopped and started again. The sweep's 0.05 and 0.15 m/s cells of the RGB-D tier and
# the ablation's "full" cells are the first 20 seeds of the 50-episode runs (c5, c15, hh) and c25.
# Usage: bash benchmarks/closed_loop_suite.sh [OUT_DIR] [STEP ...]
set -euo pipefail
OUT=${1:-docs/benchmarks/data}
shift || true
STEPS=${*:-"c5 o5 c15 c25 hh ohh hm ohm osweep csweep abl var noise nsweep oclutter abl15 abl25 clutter"}
mkdir -p "$OUT"
B=".venv/bin/dyngrasp"
RUN=(--executor process --workers 2 --no-progress --resume)
STATE=(--set obs_mode=state)  # the oracle tiers read ground truth: no images to render
bench() { local name=$1; shift; echo "== $name"; $B bench "$@" "${RUN[@]}" --out "$OUT/$name.json" | tee "$OUT/$name.txt"; }
sweep() { local name=$1; shift; echo "== $name"; $B sweep "$@" "${RUN[@]}" --out "$OUT/$name.json" | tee "$OUT/$name.txt"; }
SPEEDS=0.05,0.1,0.15,0.2,0.25,0.3,0.4,0.5,0.6
for step in $STEPS; do case $step in
  c5) bench conveyor_5_rgbd --env ConveyorGrasp-v0 --policy closed_loop --episodes 50 --seed 0 ;;
  o5) bench conveyor_5_oracle --env ConveyorGrasp-v0 --policy closed_loop --policy-arg detector=oracle \
        --episodes 50 --seed 0 "${STATE[@]}" ;;
  c15) bench conveyor_15_rgbd --env ConveyorGrasp-v0 --policy closed_loop --episodes 50 --seed 0 \
        --set conveyor.speed=0.15 ;;
  c25) bench conveyor_25_rgbd --env ConveyorGrasp-v0 --policy closed_loop --episodes 20 --seed 0 \
        --set conveyor.speed=0.25 ;;  # the ablation's "full" cell at 25 cm/s
  hh) bench handover_hold_rgbd --env HandoverGrasp-v0 --policy closed_loop --episodes 50 --seed 0 ;;
  hm) bench handover_move_rgbd --env HandoverGrasp-v0 --policy closed_loop --episodes 50 --seed 0 \
        --set handover.motion=reach_move ;;
  ohh) bench handover_hold_oracle --env HandoverGrasp-v0 --policy closed_loop --policy-arg detector=oracle \
        --episodes 50 --seed 0 "${STATE[@]}" ;;
  ohm) bench handover_move_oracle --env HandoverGrasp-v0 --policy closed_loop --policy-arg detector=oracle \
        --episodes 50 --seed 0 "${STATE[@]}" --set handover.motion=reach_move ;;
  osweep) sweep speed_sweep_oracle --env ConveyorGrasp-v0 --policy closed_loop --policy-arg detector=oracle \
        --episodes 20 --seed 0 "${STATE[@]}" --param conveyor.speed --values $SPEEDS ;;
  csweep) sweep speed_sweep_rgbd --env ConveyorGrasp-v0 --policy closed_loop --episodes 20 --seed 0 \
        --param conveyor.speed --values 0.1,0.2,0.3,0.4 ;;
  var) for m in stop_and_go varying curved; do
         bench "conveyor_${m}_rgbd" --env ConveyorGrasp-v0 --policy closed_loop --episodes 20 --seed 0 \
           --set conveyor.speed=0.1 --set conveyor.motion=$m; done ;;
  noise) bench conveyor_5_depth_noise_rgbd --env ConveyorGrasp-v0 --policy closed_loop --episodes 50 --seed 0 \
           --set camera.depth_noise=0.01
         bench conveyor_5_stereo_rgbd --env ConveyorGrasp-v0 --policy closed_loop --episodes 20 --seed 0 \
           --set camera.sensor=stereo ;;
  nsweep) for n in 0 0.005 0.01 0.02; do
         bench "noisy_oracle_${n}" --env ConveyorGrasp-v0 --policy closed_loop --policy-arg detector=noisy_oracle \
           --policy-arg noise_position=$n --episodes 20 --seed 0 "${STATE[@]}" --set conveyor.speed=0.15; done ;;
  abl|abl15|abl25) for cfg in "algorithm1:--policy-arg loop=algorithm1" \
                  "kalman:--policy-arg loop=algorithm1 --policy-arg tracker=kalman" \
                  "ruckig:--policy-arg loop=algorithm1 --policy-arg tracker=kalman --policy-arg controller=ruckig"; do
         name=${cfg%%:*}; args=${cfg#*:}
         if [ "$step" = abl ]; then
           # shellcheck disable=SC2086
           bench "ablation_${name}_conveyor_0.05" --env ConveyorGrasp-v0 --policy closed_loop $args --episodes 20 \
             --seed 0 --set conveyor.speed=0.05
           # shellcheck disable=SC2086
           bench "ablation_${name}_handover" --env HandoverGrasp-v0 --policy closed_loop $args --episodes 20 --seed 0
         else
           v=0.${step#abl}
           # shellcheck disable=SC2086
           bench "ablation_${name}_conveyor_$v" --env ConveyorGrasp-v0 --policy closed_loop $args --episodes 20 \
             --seed 0 --set conveyor.speed=$v
         fi
       done ;;
  clutter) bench clutter_rgbd --env ClutterGrasp-v0 --policy closed_loop --episodes 50 --seed 0 ;;
  oclutter) bench clutter_oracle --env ClutterGrasp-v0 --policy closed_loop --policy-arg detector=oracle \
        --episodes 50 --seed 0 "${STATE[@]}" ;;
  *) echo "unknown step $step" >&2; exit 2 ;;
esac; done
