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
# The mix of generated worlds both stages train on (20 % each), at up to 40 % of free cells.
WORLDS=(learner.worlds.max_fill=0.4
  learner.worlds.warehouse_fraction=0.2 learner.worlds.warehouse_layout_fraction=0.2
  learner.worlds.rooms_fraction=0.2 learner.worlds.obstacles_fraction=0.2)

# ship RUN FILE STAGE_JSON: RUN's final checkpoint, without its optimizer state, as
# primal2/models/FILE with its model card (STAGE_JSON: the training stage, to which its episodes
# and minutes are added). An existing file is kept: delete it to redo it.
ship() {
  [ -f "primal2/models/$2" ] && return 0
  python - "$@" <<'PY'
import json
import sys

from primal2.policy.checkpoint import load_checkpoint, strip_checkpoint

run, file, stage = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
final = load_checkpoint(f"{run}/checkpoints/final.pt")
stage.update(episodes=final.episode, minutes=round(final.extra.get("elapsed", 0.0) / 60, 1))
name = stage.pop("name")
card = {
    "name": name,
    "stages": [{"stage": "init", "from": stage.pop("from")}, {**stage, "hardware": "2 CPU cores"}],
    "reproduce": "scripts/train_free_model.sh",
    "card": "primal2/models/README.md",
}
strip_checkpoint(f"{run}/checkpoints/final.pt", f"primal2/models/{file}", extra={"model_card": card})
PY
}
MIX='"worlds": "20 % each: warehouse, random warehouses, rooms, random obstacles, mazes"'

python -m primal2 task=train learner=dagger expert=pibt learner.init=lifelong +conventions=free \
  'learner.worlds.team_range=[8,256]' "${WORLDS[@]}" \
  learner.dagger_buffer=4096 learner.agents_per_episode=16 learner.bc_lr=5e-4 learner.seed=13 \
  learner.max_minutes="$MINUTES" learner.threads=2 learner.dagger_steps=16 ray.enabled=false \
  task.progress=false hydra.run.dir="$R/dagger" "$@"
ship "$R/dagger" primal2_free.pt '{"name": "free", "from": "lifelong", "stage": "dagger",
  "expert": "pibt", "conventions": "free", "agents": [8, 256], '"$MIX"'}'

# A3C from stage 1 under the same rules: one RL worker (lifelong episodes of 128 steps, 16-128
# agents, one optimizer step per episode, the critic alone for the first 30), one worker
# imitating live PIBT; the shipped file is its 1,100th episode, chosen on suite=unseen.
python -m primal2 task=train learner=a3c observation=primal2 expert=pibt \
  learner.init="$R/dagger/checkpoints/final.pt" +conventions=free \
  'learner.worlds.team_range=[16,128]' "${WORLDS[@]}" \
  learner.critic_warmup=30 learner.rl_update=episode learner.rl_steps=128 learner.il_steps=64 \
  learner.max_episodes="${A3C_EPISODES:-1100}" learner.threads=1 ray.num_cpus=2 learner.seed=31 \
  task.progress=false hydra.run.dir="$R/a3c" ${A3C_ARGS:-}
ship "$R/a3c" primal2_free_a3c.pt '{"name": "free_a3c", "from": "free", "stage": "a3c",
  "expert": "pibt", "conventions": "free", "agents": [16, 128], "rl_workers": 1,
  "il_workers": 1, "rl_steps": 128, "il_steps": 64, "rl_update": "episode",
  "critic_warmup": 30, '"$MIX"'}'
