#!/usr/bin/env bash
# The checks that need a CUDA GPU, in about 5 minutes (well under 10) on a machine with one. Run
# from the repository root in the project's environment; figures go to stdout (docs/scaling.md
# says where each belongs):
#   1. the CUDA tests (tests marked cuda; skipped on a machine without CUDA);
#   2. a training sprint with the GPU learner: bench_training.py's A3C pipeline with
#      learner.device=cuda and one RL worker per core but one (the learner's), then a 2-minute
#      +experiment=primal2 run with learner.device=cuda that checkpoints and reloads on the CPU;
#   3. the 2048-agent decentralized planning step of the shipped network with planner.device=cuda
#      (and cpu beside it), on the lifelong warehouse.
set -euo pipefail
python - <<'PY'
import sys, torch
if not torch.cuda.is_available():
    sys.exit("gpu_check.sh: torch sees no CUDA device here (torch " + torch.__version__ + ")")
print("GPU:", torch.cuda.get_device_name(0), "| torch", torch.__version__)
PY
CORES=$(python -c "import os; print(len(os.sched_getaffinity(0)))")
WORKERS=$(( CORES > 2 ? CORES - 1 : 1 ))
RUN=${RUN:-outputs/gpu_check}

echo "== 1. CUDA tests"
python -m pytest -q -p no:cacheprovider -m cuda tests/

echo "== 2. Training sprint: GPU learner, $WORKERS RL workers on $CORES cores"
timeout 240 python benchmarks/bench_training.py --devices cuda --updates experience,gradients \
  --workers "$WORKERS" --worlds 1,4 --episodes 24 --warmup 6 || echo "(bench timed out)"
timeout 200 python -m primal2 +experiment=primal2 learner.device=cuda \
  learner.rl_workers="$WORKERS" learner.il_workers=1 ray.num_cpus=$((WORKERS + 1)) \
  learner.rl_update=episode learner.worlds_per_worker=4 learner.max_minutes=2 \
  learner.overwrite=true task.progress=false hydra.run.dir="$RUN/train"
python - "$RUN/train/checkpoints/final.pt" <<'PY'
import sys
from primal2.policy.checkpoint import load_checkpoint
ck = load_checkpoint(sys.argv[1])
net = ck.build_net()
print("GPU-trained checkpoint loads on the CPU:", ck.episode, "episodes,",
      next(net.parameters()).device)
PY

echo "== 3. 2048-agent planning step of the shipped network"
python - <<'PY'
import statistics, time
import torch
from primal2.env.environment import Environment
from primal2.planners.base import make_planner
from primal2.planners.config import PolicyPlannerConfig
from primal2.world.warehouse import generate_warehouse

for device in ("cuda", "cpu"):
    env = Environment(generate_warehouse(), 2048, mode="lifelong", max_steps=10**6, seed=0)
    planner = make_planner(PolicyPlannerConfig(checkpoint="lifelong", device=device))
    env.reset()
    env.warm_up()
    planner.reset(env)
    act, total = [], []
    for k in range(12):
        if device == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        actions = planner.act(env, 60.0)
        t1 = time.perf_counter()
        env.step(actions)
        t2 = time.perf_counter()
        if k >= 2:  # after the warm-up steps (cuDNN's autotuning, numba's first calls)
            act.append(t1 - t0)
            total.append(t2 - t0)
    print(f"planner.device={device}: planner.act {1e3 * statistics.median(act):.1f} ms, "
          f"act + env.step {1e3 * statistics.median(total):.1f} ms (median of 10, 2048 agents)")
PY
