"""The PIBT collision shield of the learned policy (planner.shield=pibt)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from primal2.env.config import ObservationConfig
from primal2.env.environment import Environment
from primal2.errors import ConfigError
from primal2.planners.config import PolicyPlannerConfig, Shield
from primal2.planners.episode import run_episode
from primal2.planners.learned import LearnedPlanner
from primal2.policy.checkpoint import save_checkpoint
from primal2.policy.config import PolicyConfig
from primal2.policy.net import make_net
from primal2.world.distance import distance_fields
from primal2.world.warehouse import generate_warehouse

SMALL = PolicyConfig(name="small", conv_channels=8, hidden=32, goal_fc=4)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    torch.manual_seed(3)
    obs = ObservationConfig()
    net = make_net(SMALL, obs)
    path = tmp_path_factory.mktemp("shield") / "p.pt"
    return save_checkpoint(path, net, None, 0, {"observation": obs, "policy": SMALL})


def planner(ckpt, shield, greedy=True, seed=0, mask_invalid=True, weight=0.0):
    return LearnedPlanner(
        PolicyPlannerConfig(
            checkpoint=str(ckpt),
            shield=shield,
            shield_weight=weight,
            threads=1,
            greedy=greedy,
            seed=seed,
            mask_invalid=mask_invalid,
        )
    )


def test_unknown_shield_is_a_config_error(ckpt):
    # The schema checks the shield when it is built, before the checkpoint loads.
    with pytest.raises(ConfigError, match=r"planner\.shield='nope': expected one of pibt"):
        planner(ckpt, "nope")
    assert PolicyPlannerConfig(shield="pibt").shield is Shield.pibt


def test_shielded_joint_moves_never_collide_and_follow_the_policy(ckpt):
    env = Environment(generate_warehouse(), 96, max_steps=40, seed=2, corridor_placement=False)
    p = planner(ckpt, Shield.pibt)
    collisions = []

    def on_step(e, actions, reached):
        if actions is not None:
            collisions.append(e.stats.collisions)

    result = run_episode(env, p, on_step=on_step)
    assert collisions[-1] == 0  # the shield resolves every conflict before the env sees it
    assert result.metrics["steps"] == 40

    # At shield_weight=inf, where the policy's favourite action is free of conflicts, the
    # shield keeps it: with all agents far apart, the shielded action equals the unshielded
    # argmax.
    env = Environment(generate_warehouse(), 4, max_steps=1, seed=5, corridor_placement=False)
    env.warm_up()
    shielded = planner(ckpt, Shield.pibt, weight=float("inf"))
    plain = planner(ckpt, None, mask_invalid=False)
    shielded.reset(env)
    plain.reset(env)
    a = shielded.act(env, 1.0)
    b = plain.act(env, 1.0)
    moves_ok = env.grid.neighbors[env.grid.flat(env.state.positions), b] >= 0
    assert np.array_equal(a[moves_ok], b[moves_ok])
    # At shield_weight=0 the distance comes first: every agent, far from the others, steps
    # along a shortest path to its goal whatever the policy prefers.
    shielded = planner(ckpt, Shield.pibt, weight=0.0)
    shielded.reset(env)
    a = shielded.act(env, 1.0)
    cells = env.grid.flat(env.state.positions)
    fields = distance_fields(env.grid)
    slots = fields.slots(env.grid.flat(env.state.goals))
    before = fields.table[slots, cells]
    after = fields.table[slots, env.grid.neighbors[cells, a]]
    np.testing.assert_array_equal(after, np.maximum(before - 1, 0))


def test_the_unshielded_unmasked_policy_collides_where_the_shield_does_not(ckpt):
    def collisions(shield):
        env = Environment(generate_warehouse(), 256, max_steps=32, seed=1, corridor_placement=False)
        p = planner(ckpt, shield, mask_invalid=False)
        run_episode(env, p)
        return env.stats.collisions

    assert collisions(None) > 0
    assert collisions(Shield.pibt) == 0


def test_sampled_shield_is_seeded_and_collision_free(ckpt):
    def run(seed):
        env = Environment(generate_warehouse(), 128, max_steps=24, seed=4, corridor_placement=False)
        actions = []
        run_episode(
            env,
            planner(ckpt, Shield.pibt, greedy=False, seed=seed),
            on_step=lambda e, a, r: actions.append(a),
        )
        return env.stats.collisions, np.stack(actions[1:])

    (c0, a0), (c1, a1), (c2, a2) = run(0), run(0), run(1)
    assert c0 == c1 == c2 == 0
    np.testing.assert_array_equal(a0, a1)
    assert not np.array_equal(a0, a2)
