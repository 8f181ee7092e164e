#!/usr/bin/env bash
# Reproduces primal2/models/primal2_free.pt (planner=primal2_free; see primal2/models/README.md)
# from the shipped lifelong model, on a 2-core CPU machine, in about 35 minutes: DAgger on
# PIBT's labels with every move rule off (conventions=free), over generated warehouses of random
# layout, rooms and doors, random obstacles, the warehouse and mazes. Then
# primal2/models/primal2_free_a3c.pt (planner=primal2_free_a3c) from it, in about 80 minutes:
# A3C under the same rules, beside live imitation of PIBT. Run from the repository root, in the
# project's environment; the arguments go to the DAgger stage (learner.resume=true continues a
# sitting), A3C_ARGS to the A3C stage.
set -euo pipefail
export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1
R=${RUNS:-outputs/free}
MINUTES=${MINUTES:-32}
python -m primal2 task=train learner=dagger expert=pibt learner.init=lifelong +conventions=free \
  'learner.worlds.team_range=[8,256]' learner.worlds.max_fill=0.4 \
  learner.worlds.warehouse_fraction=0.2 learner.worlds.warehouse_layout_fraction=0.2 \
  learner.worlds.rooms_fraction=0.2 learner.worlds.obstacles_fraction=0.2 \
  learner.dagger_buffer=4096 learner.agents_per_episode=16 learner.bc_lr=5e-4 learner.seed=13 \
  learner.max_minutes="$MINUTES" learner.threads=2 learner.dagger_steps=16 ray.enabled=false \
  task.progress=false hydra.run.dir="$R/dagger" "$@"

# The model ships without its optimizer state, with its model card. An existing file is kept:
# delete primal2/models/primal2_free.pt to redo it.
if [ ! -f primal2/models/primal2_free.pt ]; then
  python - "$R" <<'PY'
import sys

from primal2.policy.checkpoint import load_checkpoint, strip_checkpoint

runs = sys.argv[1]
final = load_checkpoint(f"{runs}/dagger/checkpoints/final.pt")
card = {
    "name": "free",
    "stages": [
        {"stage": "init", "from": "lifelong"},
        {"stage": "dagger", "expert": "pibt", "conventions": "free", "agents": [8, 256],
         "worlds": "20 % each: warehouse, random warehouses, rooms, random obstacles, mazes",
         "episodes": final.episode, "minutes": round(final.extra.get("elapsed", 0.0) / 60, 1),
         "hardware": "2 CPU cores"},
    ],
    "reproduce": "scripts/train_free_model.sh",
    "card": "primal2/models/README.md",
}
strip_checkpoint(f"{runs}/dagger/checkpoints/final.pt", "primal2/models/primal2_free.pt",
                 extra={"model_card": card})
PY
fi

# A3C from stage 1 under the same rules: one RL worker (lifelong episodes of 128 steps, 16-128
# agents, one optimizer step per episode, the critic alone for the first 30), one worker
# imitating live PIBT; the shipped file is its 1,100th episode, chosen on suite=unseen.
python -m primal2 task=train learner=a3c observation=primal2 expert=pibt \
  learner.init="$R/dagger/checkpoints/final.pt" +conventions=free \
  'learner.worlds.team_range=[16,128]' learner.worlds.max_fill=0.4 \
  learner.worlds.warehouse_fraction=0.2 learner.worlds.warehouse_layout_fraction=0.2 \
  learner.worlds.rooms_fraction=0.2 learner.worlds.obstacles_fraction=0.2 \
  learner.critic_warmup=30 learner.rl_update=episode learner.rl_steps=128 learner.il_steps=64 \
  learner.max_episodes="${A3C_EPISODES:-1100}" learner.threads=1 ray.num_cpus=2 learner.seed=31 \
  task.progress=false hydra.run.dir="$R/a3c" ${A3C_ARGS:-}

if [ ! -f primal2/models/primal2_free_a3c.pt ]; then
  python - "$R" <<'PY'
import sys

from primal2.policy.checkpoint import load_checkpoint, strip_checkpoint

runs = sys.argv[1]
final = load_checkpoint(f"{runs}/a3c/checkpoints/final.pt")
card = {
    "name": "free_a3c",
    "stages": [
        {"stage": "init", "from": "free"},
        {"stage": "a3c", "expert": "pibt", "conventions": "free", "agents": [16, 128],
         "rl_workers": 1, "il_workers": 1, "rl_steps": 128, "il_steps": 64,
         "rl_update": "episode", "critic_warmup": 30,
         "worlds": "20 % each: warehouse, random warehouses, rooms, random obstacles, mazes",
         "episodes": final.episode, "minutes": round(final.extra.get("elapsed", 0.0) / 60, 1),
         "hardware": "2 CPU cores"},
    ],
    "reproduce": "scripts/train_free_model.sh",
    "card": "primal2/models/README.md",
}
strip_checkpoint(f"{runs}/a3c/checkpoints/final.pt", "primal2/models/primal2_free_a3c.pt",
                 extra={"model_card": card})
PY
fi
