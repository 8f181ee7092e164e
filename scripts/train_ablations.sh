#!/usr/bin/env bash
# Trains the four learned planners of the paper's Fig. 7 and Table I at one budget each, from
# scratch, on a 2-core CPU machine: PRIMAL2, PRIMAL2 without conventions, PRIMAL2 without
# conventions and without the corridor channels, and PRIMAL (v1). Every variant gets the same
# two stages, run side by side so that they share the machine alike:
#   1. behaviour cloning on one set of ODrM* demonstrations, rendered in the variant's own
#      observation and masked by its own conventions (BC_STEPS optimizer steps);
#   2. A3C with the valid loss and live ODrM* imitation, the variant's +experiment= recipe
#      (A3C_EPISODES episodes, RL and IL together).
# The budgets are counts, not minutes, so a busy machine slows every variant without changing
# what each one learns from. Run from the repository root, in the project's environment; a
# finished stage (its run dir holds stage.done) is skipped and a stopped one resumes from its
# latest.pt, so a rerun picks up where one stopped.
#   BC_STEPS=300 A3C_EPISODES=300 scripts/train_ablations.sh
set -euo pipefail
export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1
D=${DATASETS:-datasets}
R=${RUNS:-outputs/ablations}
BC_STEPS=${BC_STEPS:-300}
A3C_EPISODES=${A3C_EPISODES:-300}

# The demonstrations (about 1 min): ODrM* (eps=2) on the paper's randomized 8-agent mazes.
if [ ! -f "$D/odrmstar8/manifest.json" ]; then
  python -m primal2 task=record expert=odrmstar expert.inflation=2 expert.time_limit=5 \
    dataset.root="$D" dataset.name=odrmstar8 dataset.episodes=800 task.progress=false \
    hydra.run.dir="$R/record_odrmstar8"
fi

# variant name, +experiment= recipe, and the observation and convention keys of its BC stage
variant() {
  local name=$1 experiment=$2
  shift 2
  local bc="$R/$name/bc" a3c="$R/$name/a3c"
  if [ ! -f "$bc/stage.done" ]; then
    python -m primal2 task=train learner=bc "learner.dataset=[$D/odrmstar8]" \
      learner.max_episodes="$BC_STEPS" learner.threads=1 learner.agents_per_episode=8 \
      learner.cache_mb=4000 learner.resume="$([ -f "$bc/checkpoints/latest.pt" ] && echo true || echo false)" \
      task.progress=false "$@" hydra.run.dir="$bc"
    touch "$bc/stage.done"
  fi
  if [ ! -f "$a3c/stage.done" ]; then
    python -m primal2 +experiment="$experiment" learner.init="$bc/checkpoints/final.pt" \
      learner.max_episodes="$A3C_EPISODES" learner.threads=1 ray.num_cpus=2 \
      learner.resume="$([ -f "$a3c/checkpoints/latest.pt" ] && echo true || echo false)" \
      task.progress=false hydra.run.dir="$a3c"
    touch "$a3c/stage.done"
  fi
}

pids=()
variant primal2 primal2 observation=primal2 & pids+=($!)
variant no_conventions ablation_no_conventions observation=primal2 +conventions=none & pids+=($!)
variant no_corridor ablation_no_corridor observation=no_corridor +conventions=none & pids+=($!)
variant primal1 primal1 observation=primal1 +conventions=none & pids+=($!)
failed=0
for p in "${pids[@]}"; do wait "$p" || failed=1; done
[ "$failed" = 0 ] || exit 1

# The PRIMAL (v1) model ships (planner=primal): its weights without the optimizer state, with
# its model card. An existing file is kept: delete primal2/models/primal_lifelong.pt to redo it.
if [ ! -f primal2/models/primal_lifelong.pt ]; then
  python - "$R" "$BC_STEPS" "$A3C_EPISODES" <<'PY'
import sys

from primal2.policy.checkpoint import load_checkpoint, strip_checkpoint

runs, bc_steps, a3c_episodes = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
bc = load_checkpoint(f"{runs}/primal1/bc/checkpoints/final.pt")
a3c = load_checkpoint(f"{runs}/primal1/a3c/checkpoints/final.pt")
card = {
    "name": "primal",
    "stages": [
        {"stage": "record", "expert": "odrmstar", "inflation": 2, "episodes": 800, "agents": 8},
        {"stage": "bc", "observation": "primal1", "conventions": "none", "steps": bc_steps,
         "minutes": round(bc.extra.get("elapsed", 0.0) / 60, 1)},
        {"stage": "a3c", "experiment": "primal1", "episodes": a3c_episodes,
         "minutes": round(a3c.extra.get("elapsed", 0.0) / 60, 1)},
    ],
    "reproduce": "scripts/train_ablations.sh",
    "card": "primal2/models/README.md",
}
strip_checkpoint(f"{runs}/primal1/a3c/checkpoints/final.pt", "primal2/models/primal_lifelong.pt",
                 extra={"model_card": card})
PY
fi
