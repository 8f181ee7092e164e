#!/usr/bin/env bash
# Reproduces the models of primal2/models (see its README.md) on a 2-core CPU machine, about
# 4.2 hours in all. Run from the repository root, in the project's environment. Every stage
# resumes: rerun a stage's command with learner.resume=true (training) or as is (recording).
set -euo pipefail
export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1
D=${DATASETS:-datasets}
R=${RUNS:-outputs/shipped}
# The shipped models were trained under the original's corridor rule, where nobody in a corridor
# ever turns back (they run by default with the paper's deadlock exception; docs/rules.md).
ORIG=conventions.reverse_in_deadlock=false

# 1. Demonstrations (~3 min): ODrM* (eps=2) on the paper's randomized 8-agent mazes, and PIBT for
#    larger teams on larger mazes.
python -m primal2 task=record expert=odrmstar expert.inflation=2 expert.time_limit=5 \
  dataset.root=$D dataset.name=odrmstar8 dataset.episodes=800 task.progress=false $ORIG \
  hydra.run.dir=$R/record_odrmstar8
python -m primal2 task=record expert=pibt dataset.root=$D dataset.name=pibt_maze32 \
  dataset.episodes=150 'dataset.worlds.team_range=[32,32]' 'dataset.worlds.size_range=[30,70]' \
  dataset.max_steps=256 dataset.seed=1 task.progress=false $ORIG hydra.run.dir=$R/record_pibt_maze32
python -m primal2 task=record expert=pibt dataset.root=$D dataset.name=pibt_maze128 \
  dataset.episodes=100 'dataset.worlds.team_range=[128,128]' 'dataset.worlds.size_range=[60,70]' \
  'dataset.worlds.density_range=[0.2,0.5]' dataset.max_steps=256 dataset.seed=2 \
  dataset.worlds.corridor_placement=false task.progress=false $ORIG \
  hydra.run.dir=$R/record_pibt_maze128

# 2. Offline imitation (35 min): behaviour cloning with the valid loss on the three datasets.
python -m primal2 task=train learner=bc \
  "learner.dataset=[$D/odrmstar8,$D/pibt_maze32,$D/pibt_maze128]" \
  learner.max_minutes=35 learner.threads=1 learner.agents_per_episode=16 learner.cache_mb=8000 \
  task.progress=false $ORIG hydra.run.dir=$R/bc

# 3. DAgger (45 min): the policy acts on mazes and the warehouse with 16-512 agents, PIBT labels.
python -m primal2 task=train learner=dagger expert=pibt \
  learner.init=$R/bc/checkpoints/final.pt 'learner.worlds.team_range=[16,512]' \
  learner.worlds.warehouse_fraction=0.6 learner.dagger_buffer=4096 learner.agents_per_episode=32 \
  learner.bc_lr=5e-4 learner.seed=1 learner.max_minutes=45 learner.threads=1 \
  learner.dagger_steps=16 ray.enabled=false task.progress=false $ORIG hydra.run.dir=$R/dagger

# 4. RL fine-tuning (12 min): A3C with the valid loss, half of the episodes imitating live ODrM*
#    (the paper's +experiment=primal2). The shipped models' A3C stages put the valid loss on the
#    imitation episodes too (IL_VALID; the default is cross-entropy alone, as the original).
IL_VALID=learner.il_valid=true
python -m primal2 +experiment=primal2 learner.init=$R/dagger/checkpoints/final.pt \
  learner.max_minutes=12 learner.threads=1 ray.num_cpus=2 task.progress=false $ORIG $IL_VALID \
  hydra.run.dir=$R/a3c

# 5. DAgger again (50 min), from stage 4, with two changes: PIBT labels that the conventions
#    forbid (16-40 % of them) are left out of the imitation loss, and 30 % of the steps replay
#    the recorded maze demonstrations, so that small teams on mazes are not forgotten. Its
#    final.pt is the lifelong model.
python -m primal2 task=train learner=dagger expert=pibt \
  learner.init=$R/a3c/checkpoints/final.pt "learner.dataset=[$D/odrmstar8,$D/pibt_maze32]" \
  learner.dataset_fraction=0.3 learner.invalid_labels=drop 'learner.worlds.team_range=[8,512]' \
  learner.worlds.warehouse_fraction=0.6 learner.dagger_buffer=4096 learner.agents_per_episode=16 \
  learner.bc_lr=5e-4 learner.seed=3 learner.max_minutes=50 learner.threads=1 \
  learner.cache_mb=8000 learner.dagger_steps=16 ray.enabled=false task.progress=false $ORIG \
  hydra.run.dir=$R/dagger2

# 6. The one-shot model (15 + 6 min): DAgger in one-shot episodes (agents leave at their goals),
#    8-128 agents on mazes, from the stage-4 model; then A3C (+experiment=primal2_oneshot).
python -m primal2 task=train learner=dagger expert=pibt learner.worlds.mode=oneshot \
  learner.init=$R/a3c/checkpoints/final.pt 'learner.worlds.team_range=[8,128]' \
  learner.worlds.warehouse_fraction=0.0 learner.dagger_buffer=4096 learner.agents_per_episode=32 \
  learner.bc_lr=5e-4 learner.seed=2 learner.max_minutes=15 learner.threads=1 \
  ray.num_cpus=2 task.progress=false $ORIG hydra.run.dir=$R/oneshot
python -m primal2 +experiment=primal2_oneshot learner.init=$R/oneshot/checkpoints/final.pt \
  learner.max_minutes=6 learner.threads=1 ray.num_cpus=2 task.progress=false $ORIG $IL_VALID \
  hydra.run.dir=$R/a3c_oneshot

# 7. One-shot episodes again (15 + 6 min), as in stage 6 but from the stage-5 model, with the
#    forbidden PIBT labels left out and the convolutions in bfloat16 (on a CPU without bfloat16
#    units, drop learner.precision=bfloat16: it is slower there).
python -m primal2 task=train learner=dagger expert=pibt learner.worlds.mode=oneshot \
  learner.init=$R/dagger2/checkpoints/final.pt 'learner.worlds.team_range=[8,128]' \
  learner.worlds.warehouse_fraction=0.0 learner.dagger_buffer=4096 learner.agents_per_episode=32 \
  learner.bc_lr=5e-4 learner.seed=2 learner.max_minutes=15 learner.threads=1 \
  learner.invalid_labels=drop learner.precision=bfloat16 ray.num_cpus=2 task.progress=false $ORIG \
  hydra.run.dir=$R/oneshot2
python -m primal2 +experiment=primal2_oneshot learner.init=$R/oneshot2/checkpoints/final.pt \
  learner.max_minutes=6 learner.threads=1 learner.precision=bfloat16 ray.num_cpus=2 \
  task.progress=false $ORIG $IL_VALID hydra.run.dir=$R/a3c_oneshot2

# 8. The mean of weights (seconds) of four descendants of stage 4 (a model soup): stage 5,
#    stage 6 (the one-shot model) and both steps of stage 7. It writes $R/average/averaged.pt,
#    and refuses to overwrite it: delete it to redo this stage.
python -m primal2 task=average "task.checkpoints=[$R/dagger2/checkpoints/final.pt,\
$R/a3c_oneshot/checkpoints/final.pt,$R/oneshot2/checkpoints/final.pt,\
$R/a3c_oneshot2/checkpoints/final.pt]" hydra.run.dir=$R/average

# 9. One-shot episodes from the stage-8 mean (15 + 6 min), as stage 7.
python -m primal2 task=train learner=dagger expert=pibt learner.worlds.mode=oneshot \
  learner.init=$R/average/averaged.pt 'learner.worlds.team_range=[8,128]' \
  learner.worlds.warehouse_fraction=0.0 learner.dagger_buffer=4096 learner.agents_per_episode=32 \
  learner.bc_lr=5e-4 learner.seed=4 learner.max_minutes=15 learner.threads=1 \
  learner.invalid_labels=drop learner.precision=bfloat16 ray.num_cpus=2 task.progress=false $ORIG \
  hydra.run.dir=$R/oneshot3
python -m primal2 +experiment=primal2_oneshot learner.init=$R/oneshot3/checkpoints/final.pt \
  learner.seed=5 learner.max_minutes=6 learner.threads=1 learner.precision=bfloat16 \
  ray.num_cpus=2 task.progress=false $ORIG $IL_VALID hydra.run.dir=$R/a3c_oneshot3

# 10. The lifelong model (seconds): the mean of stage 8 and both steps of stage 9.
python -m primal2 task=average "task.checkpoints=[$R/average/averaged.pt,\
$R/oneshot3/checkpoints/final.pt,$R/a3c_oneshot3/checkpoints/final.pt]" \
  hydra.run.dir=$R/average2

# 11. Strip the optimizer state into primal2/models (see its README.md for the model card).
python - <<PY
from primal2.policy.checkpoint import strip_checkpoint
strip_checkpoint("$R/average2/averaged.pt", "primal2/models/primal2_lifelong.pt")
strip_checkpoint("$R/a3c_oneshot/checkpoints/final.pt", "primal2/models/primal2_oneshot.pt")
PY
