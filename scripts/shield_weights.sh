#!/usr/bin/env bash
# The PIBT shield's weight (planner.shield_weight), measured beside PIBT and the unshielded
# policy on the same scenarios: by default 3 of suite=unseen's tuning maps, 64 and 128 agents,
# 128 lifelong steps, 2 seeds, one job after another in this process (no Ray), then one report.
# Usage: scripts/shield_weights.sh OUT_DIR [WEIGHT...]; $KEYS: overrides for every job, $SHIELD:
# for the shielded ones (their labels get $TAG, e.g. SHIELD=planner.greedy=true TAG=-greedy).
# A rerun into the same OUT_DIR skips the scenarios already done (so the baselines run once).
# The figures of docs/rules.md#the-pibt-shield: the tuning maps, sampled and greedy, then the
# held-out maps once, at the chosen default:
#   scripts/shield_weights.sh tune 0 0.05 0.1 0.25 0.5 1 inf
#   SHIELD=planner.greedy=true TAG=-greedy scripts/shield_weights.sh tune 0 0.05 0.25
#   SUITE=unseen_heldout \
#     MAPS='[empty-48-48,random-64-64-10,room-64-64-8,maze-128-128-10,ht_chantry,lak303d]' \
#     scripts/shield_weights.sh heldout 0
set -euo pipefail
export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1
OUT=${1:?usage: scripts/shield_weights.sh OUT_DIR [WEIGHT...]}
shift
WEIGHTS=("$@")
[ ${#WEIGHTS[@]} -gt 0 ] || WEIGHTS=(0 0.05 0.1 0.25 0.5 1 inf)
SUITE=${SUITE:-unseen}
MAPS=${MAPS:-'[room-32-32-4,random-32-32-10,den312d]'}
read -r -a EXTRA <<< "${KEYS:-}"
read -r -a SHIELD_KEYS <<< "${SHIELD:-}"
CELLS=(task=evaluate "suite=$SUITE" "suite.maps=$MAPS" "suite.team_sizes=${TEAMS:-[64,128]}"
  "suite.max_steps=${STEPS:-128}" "suite.scenarios_per_cell=${SEEDS:-2}" suite.save_episodes=0
  ray.enabled=false "${EXTRA[@]}")
run() {  # LABEL KEY=VALUE...
  local label=$1
  shift
  python -m primal2 "${CELLS[@]}" "$@" task.label="$label" hydra.run.dir="$OUT/$label"
}
run pibt planner=pibt
run primal2 planner=primal2 planner.threads=1
for w in "${WEIGHTS[@]}"; do
  run "shield${TAG:-}-w$w" planner=primal2 planner.threads=1 planner.shield=pibt \
    planner.shield_weight="$w" "${SHIELD_KEYS[@]}"
done
python -m primal2 task=report path="$OUT"
