#!/usr/bin/env bash
# The runs behind docs/results.md: the paper's Fig. 5, 6 and 7 and Table I on stated subsets,
# then the figures and tables by task=report. Run from the repository root, in the project's
# environment, after scripts/train_ablations.sh (Fig. 7's models). Every evaluation resumes:
# rerun the script and the scenarios already in a results.jsonl are skipped.
#   scripts/paper_results.sh            # everything (several hours on 2 cores)
#   FIGURES=docs/img/results scripts/paper_results.sh
set -uo pipefail
export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1
O=${RESULTS:-outputs/results}
A=${RUNS:-outputs/ablations}
F=${FIGURES:-$O/figures}
# The paper's 60 s per planning call; centralized planners run in one process (ray.enabled=false)
# so that each call has a core to itself as far as the machine allows.
CENTRAL=(ray.enabled=false planner.time_limit=60)
ev() { python -m primal2 task=evaluate task.progress=false "$@"; }
# The learned planners: one torch thread per Ray worker (two workers on two cores).
evl() { ev planner.threads=1 "$@"; }

# Fig. 5 and 6: one representative world (size 40, density 0.3, corridor length 10), 4-128
# agents, 2 scenarios per team size; the 95 % success metric from 3 subsets (the paper: 10).
ONE=('suite.sizes=[40]' 'suite.densities=[0.3]' 'suite.corridor_lengths=[10]'
  'suite.team_sizes=[4,8,16,32,64,128]' suite.scenarios_per_cell=2)
evl suite=paper_oneshot "${ONE[@]}" planner=primal2_oneshot "task.label='PRIMAL2 (shipped)'" \
  hydra.run.dir=$O/fig5/primal2
ev suite=paper_oneshot "${ONE[@]}" suite.subsets=3 "${CENTRAL[@]}" planner=odrmstar \
  planner.inflation=10 "task.label='ODrM* (eps=10)'" hydra.run.dir=$O/fig5/odrmstar
ev suite=paper_oneshot "${ONE[@]}" suite.subsets=3 "${CENTRAL[@]}" planner=cbsh \
  task.label=CBSH-RCT hydra.run.dir=$O/fig5/cbsh
evl suite=paper_lifelong "${ONE[@]}" planner=primal2 "task.label='PRIMAL2 (shipped)'" \
  hydra.run.dir=$O/fig6/primal2
evl suite=paper_lifelong "${ONE[@]}" planner=primal task.label=PRIMAL hydra.run.dir=$O/fig6/primal
ev suite=paper_lifelong "${ONE[@]}" planner=pibt task.label=PIBT hydra.run.dir=$O/fig6/pibt
ev suite=paper_lifelong "${ONE[@]}" "${CENTRAL[@]}" planner=pbs hydra.run.dir=$O/fig6/pbs
ev suite=paper_lifelong "${ONE[@]}" "${CENTRAL[@]}" planner=odrmstar planner.inflation=3 \
  "task.label='ODrM* (eps=3)'" hydra.run.dir=$O/fig6/odrmstar

# Fig. 7: the equal-budget models of scripts/train_ablations.sh on 12 worlds (sizes 20 and 40,
# densities 0.3 and 0.65, corridor lengths 1, 10 and 20), 4-128 agents (20-sized worlds up to
# 32, as the paper's suite), 2 scenarios per cell; PRIMAL at the same budget and PIBT beside them.
W12=(suite=paper_lifelong 'suite.sizes=[20,40]' 'suite.densities=[0.3,0.65]'
  'suite.corridor_lengths=[1,10,20]' 'suite.team_sizes=[4,8,16,32,64,128]' suite.scenarios_per_cell=2)
evl "${W12[@]}" "task.label='PRIMAL2 (equal budget)'" planner=primal2 \
  planner.checkpoint=$A/primal2/a3c/checkpoints/final.pt hydra.run.dir=$O/fig7/primal2
evl "${W12[@]}" "task.label='no conventions'" planner=primal2 +conventions=none \
  planner.checkpoint=$A/no_conventions/a3c/checkpoints/final.pt hydra.run.dir=$O/fig7/no_conventions
evl "${W12[@]}" "task.label='no conventions, no corridor maps'" planner=primal2 +conventions=none \
  observation=no_corridor planner.checkpoint=$A/no_corridor/a3c/checkpoints/final.pt \
  hydra.run.dir=$O/fig7/no_corridor
evl "${W12[@]}" planner=primal "task.label='PRIMAL (equal budget)'" \
  planner.checkpoint=$A/primal1/a3c/checkpoints/final.pt hydra.run.dir=$O/fig7/primal
ev "${W12[@]}" planner=pibt hydra.run.dir=$O/fig7/pibt

# Table I: the two moving.ai maps of the paper's plots, 4-2048 agents, 1 scenario per team size.
T1=(suite=movingai 'suite.maps=[maze-32-32-4,warehouse-10-20-10-2-1]' suite.scenarios_per_cell=1)
evl "${T1[@]}" planner=primal2 "task.label='PRIMAL2 (shipped)'" hydra.run.dir=$O/table1/primal2
evl "${T1[@]}" planner=primal task.label=PRIMAL hydra.run.dir=$O/table1/primal
ev "${T1[@]}" planner=pibt task.label=PIBT hydra.run.dir=$O/table1/pibt
ev "${T1[@]}" "${CENTRAL[@]}" planner=pbs hydra.run.dir=$O/table1/pbs
# ODrM* up to 128 agents: every call of a larger team runs into its 60 s (as in the paper).
ev "${T1[@]}" "${CENTRAL[@]}" 'suite.team_sizes=[4,8,16,32,64,128]' planner=odrmstar \
  planner.inflation=3 "task.label='ODrM* (eps=3)'" hydra.run.dir=$O/table1/odrmstar
ev "${T1[@]}" "${CENTRAL[@]}" planner=cbsh task.label=CBSH-RCT hydra.run.dir=$O/table1/cbsh

# The figures and tables, one folder each.
for fig in fig5 fig6 fig7 table1; do
  python -m primal2 task=report path=$O/$fig task.out_dir=$F/$fig task.progress=false > /dev/null
done
