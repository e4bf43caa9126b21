import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from hrl_trpo.envs.make import puddle
from hrl_trpo.envs.puddle import (
    DEFAULT_START,
    ENV_ID,
    MAX_EPISODE_STEPS,
    MOVES,
    PuddleWorld,
    in_goal,
    register,
    reward,
)

UP, DOWN, LEFT, RIGHT = (np.int64(a) for a in range(4))
GRID_H = 0.005


@pytest.mark.parametrize(
    ("xy", "expected"),
    [
        ((0.9, 0.1), -1.0),  # far from both puddles
        (DEFAULT_START, -1.0),
        ((0.2, 0.75), -41.0),  # on the horizontal puddle's centre line
        ((0.45, 0.5), -41.0),  # on the vertical puddle's centre line
        ((0.45, 0.75), -81.0),  # on both centre lines: both penalties
        ((0.4, 0.7), -41.0),  # 0.05 from both segments: 20 + 20
        ((0.2, 0.8), -21.0),  # 0.05 above the horizontal segment
        ((0.05, 0.75), -21.0),  # 0.05 beyond its left end (the capsule's round cap)
        ((0.45, 0.35), -21.0),  # 0.05 below the vertical segment's end
        ((0.2, 0.85), -1.0),  # on the edge: no penalty
        ((0.0, 0.75), -1.0),  # the left wall touches the cap's edge: a free way around
    ],
)
def test_reward_at_known_positions(xy, expected):
    assert reward(np.array(xy)) == pytest.approx(expected, abs=1e-9)


def test_reward_is_vectorised_and_penalises_only_inside_puddles():
    rng = np.random.default_rng(0)
    xy = rng.random((1000, 2))
    r = reward(xy)
    assert r.shape == (1000,)
    assert np.allclose(r, [reward(p) for p in xy])
    far = np.all(puddle.puddle_distances(xy) >= 0.1, axis=-1)
    assert np.all(r[far] == -1.0) and np.all(r[~far] < -1.0)


def test_step_rewards_the_new_state():
    env = PuddleWorld(start=(0.2, 0.7), noise=0.0)  # start penalty 20, target on the centre line
    env.reset(seed=0)
    obs, r, term, trunc, _ = env.step(UP)
    assert obs == pytest.approx([0.2, 0.75])
    assert r == pytest.approx(-41.0)
    assert (term, trunc) == (False, False)


def test_goal_terminates_with_step_reward():
    env = PuddleWorld(start=(0.93, 0.93), noise=0.0)
    env.reset(seed=0)
    obs, r, term, _, _ = env.step(UP)
    assert obs.sum() > 1.9 and term and r == -1.0


def test_terminated_exactly_in_goal():
    env = PuddleWorld(start="uniform")
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    goals = 0
    for _ in range(20):
        env.reset()
        for _ in range(100):  # random up/right moves reach the goal within ~40 steps
            obs, _, term, trunc, _ = env.step(rng.choice([UP, RIGHT]))
            assert term == in_goal(obs) and not trunc
            if term:
                goals += 1
                break
    assert goals == 20


def test_time_limit_truncates_via_gym_make():
    env = gym.make(ENV_ID)
    assert env.spec.max_episode_steps == MAX_EPISODE_STEPS == 200
    env.reset(seed=0)
    for t in range(1, MAX_EPISODE_STEPS + 1):
        obs, _, term, trunc, _ = env.step(LEFT)  # pressing left never reaches the goal
        assert not term
        assert trunc == (t == MAX_EPISODE_STEPS)
        assert env.observation_space.contains(obs)


def test_register_is_idempotent():
    register()
    register()
    assert gym.spec(ENV_ID).entry_point == "hrl_trpo.envs.puddle:PuddleWorld"


@pytest.mark.parametrize(
    ("start", "action", "expected"),
    [
        ((0.02, 0.5), LEFT, (0.0, 0.5)),
        ((0.97, 0.2), RIGHT, (1.0, 0.2)),
        ((0.5, 0.03), DOWN, (0.5, 0.0)),
    ],
)
def test_walls_clip(start, action, expected):
    env = PuddleWorld(start=start, noise=0.0)
    env.reset(seed=0)
    assert env.step(action)[0] == pytest.approx(expected)


def test_pressing_into_a_corner_stays_in_the_box():
    env = PuddleWorld(start=(0.1, 0.1))
    env.reset(seed=0)
    obs = np.stack([env.step(a)[0] for a in [LEFT, DOWN] * 200])
    assert obs.dtype == np.float64 and np.all(obs >= 0.0) and np.all(obs <= 1.0)
    assert np.all(obs[10:] < 0.05)  # clipped at the corner, only noise moves it off
    assert np.any(obs[10:] == 0.0)


def _trajectory(env: PuddleWorld, seed: int, actions: np.ndarray) -> np.ndarray:
    first, _ = env.reset(seed=seed)
    return np.stack([first] + [env.step(a)[0] for a in actions])


@pytest.mark.parametrize("start", [DEFAULT_START, "uniform"])
def test_noise_is_seeded(start):
    actions = np.random.default_rng(0).integers(0, 4, size=50)
    a = _trajectory(PuddleWorld(start=start), 7, actions)
    b = _trajectory(PuddleWorld(start=start), 7, actions)
    c = _trajectory(PuddleWorld(start=start), 8, actions)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[1:], c[1:])


def test_noise_free_moves_are_exact():
    actions = np.array([RIGHT, RIGHT, UP, LEFT, DOWN, DOWN])
    det = _trajectory(PuddleWorld(noise=0.0), 0, actions)
    np.testing.assert_allclose(det[-1], [0.25, 0.45])
    assert not np.allclose(_trajectory(PuddleWorld(), 0, actions)[-1], det[-1], atol=1e-3)


@pytest.mark.parametrize("action", range(4))
def test_each_action_moves_its_way(action):
    n = 2000
    env = PuddleWorld(start=(0.75, 0.25))
    env.reset(seed=action)
    steps = np.stack([env.step(np.int64(action))[0] - env.reset()[0] for _ in range(n)])
    assert np.abs(steps.mean(0) - MOVES[action]).max() < 5 * 0.01 / np.sqrt(n)
    np.testing.assert_allclose(steps.std(0), 0.01, rtol=0.1)
    assert abs(np.corrcoef(steps.T)[0, 1]) < 0.1  # independent noise per coordinate


def test_uniform_start_covers_the_non_goal_square():
    env = PuddleWorld(start="uniform")
    env.reset(seed=0)
    starts = np.stack([env.reset()[0] for _ in range(3000)])
    assert not in_goal(starts).any()
    assert np.all(starts.min(0) < 0.01) and np.all(starts.max(0) > 0.99)
    np.testing.assert_allclose(starts.mean(0), 0.5, atol=0.02)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"start": (0.95, 0.96)},
        {"start": (1.2, 0.5)},
        {"start": (0.5,)},
        {"start": "random"},
        {"noise": -1.0},
    ],
)
def test_bad_arguments_raise(kwargs):
    with pytest.raises(ValueError):
        PuddleWorld(**kwargs)


def test_bad_action_raises():
    env = PuddleWorld()
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(4)


@pytest.mark.parametrize("start", [DEFAULT_START, "uniform"])
def test_gymnasium_env_checker_passes(start):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(PuddleWorld(start=start), skip_render_check=True)


# Route costs: the cost (-return) of the cheapest path from a state to the goal, in the
# deterministic continuum limit: a 4-connected grid of spacing h whose edges cost h/0.05 steps
# of (1 + puddle penalty at the node entered). A route is forced by cutting the other gap:
# "over" (round the left end of the horizontal puddle) cuts the gap below the vertical puddle,
# "under" (below the vertical puddle) cuts the gap between the horizontal puddle and the wall;
# cutting both leaves only paths through a puddle.
CUTS = {"over": ("below",), "under": ("left",), "through": ("below", "left"), "any": ()}


def _grid(h: float) -> np.ndarray:
    g = np.linspace(0.0, 1.0, round(1 / h) + 1)
    return np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1)


def _cost_to_go(route: str, h: float = GRID_H) -> np.ndarray:
    """Cheapest cost from each grid node to the goal along ``route``; inf where cut off."""
    xy = _grid(h)
    x, y = xy[..., 0].ravel(), xy[..., 1].ravel()
    blocked = np.zeros(x.size, bool)
    if "below" in CUTS[route]:
        blocked |= (np.abs(x - 0.45) < h / 2) & (y <= 0.4 + 1e-9)
    if "left" in CUTS[route]:
        blocked |= (np.abs(y - 0.75) < h / 2) & (x <= 0.1 + 1e-9)
    n = xy.shape[0]
    idx = np.arange(n * n).reshape(n, n)
    pairs = [(idx[:-1], idx[1:]), (idx[1:], idx[:-1]), (idx[:, :-1], idx[:, 1:])]
    pairs.append((idx[:, 1:], idx[:, :-1]))
    src = np.concatenate([a.ravel() for a, _ in pairs])
    dst = np.concatenate([b.ravel() for _, b in pairs])
    keep = ~blocked[src] & ~blocked[dst]
    cost = (h / puddle.STEP_SIZE) * -reward(xy).ravel()
    # reversed edges give distances *to* the goal nodes, all sources at once
    graph = coo_matrix((cost[dst[keep]], (dst[keep], src[keep])), shape=(n * n, n * n)).tocsr()
    togo = dijkstra(graph, indices=np.flatnonzero(in_goal(xy).ravel()), min_only=True)
    return togo.reshape(n, n)


@pytest.fixture(scope="module")
def cost_to_go() -> dict[str, np.ndarray]:
    return {route: _cost_to_go(route) for route in CUTS}


def _at(table: np.ndarray, xy) -> float:
    i, j = np.rint(np.asarray(xy) / GRID_H).astype(int)
    return float(table[i, j])


def test_default_start_has_two_equally_good_routes(cost_to_go):
    over, under = _at(cost_to_go["over"], DEFAULT_START), _at(cost_to_go["under"], DEFAULT_START)
    # Manhattan length 1.6 either way (left 0.2 + up-right 1.4; down 0.2 + up-right 1.4)
    assert over == pytest.approx(32.0) and under == pytest.approx(32.0)
    assert abs(over - under) / min(over, under) < 0.1
    assert _at(cost_to_go["any"], DEFAULT_START) == pytest.approx(min(over, under))
    assert _at(cost_to_go["through"], DEFAULT_START) > 1.5 * max(over, under)


def test_route_costs_tell_the_sides_apart(cost_to_go):
    """Off the balance line y = x + 0.3 one route is cheaper, so the check above can fail."""
    assert _at(cost_to_go["over"], (0.1, 0.6)) == pytest.approx(28.0)
    assert _at(cost_to_go["under"], (0.1, 0.6)) == pytest.approx(36.0)
    assert _at(cost_to_go["over"], (0.3, 0.4)) == pytest.approx(36.0)
    assert _at(cost_to_go["under"], (0.3, 0.4)) == pytest.approx(28.0)


def test_routes_are_equally_good_under_noise(cost_to_go):
    """Greedy walkers on each route's cost-to-go, in the noisy env, pay within 10% of each other."""
    env = PuddleWorld()
    env.reset(seed=0)
    costs = {}
    for route in ("over", "under"):
        togo = cost_to_go[route]
        returns = []
        for _ in range(100):
            obs, _ = env.reset()
            total, term, trunc = 0.0, False, False
            while not (term or trunc):
                nxt = np.clip(obs + MOVES, 0.0, 1.0)
                q = -reward(nxt) + np.array([_at(togo, p) for p in nxt])
                obs, r, term, trunc, _ = env.step(np.int64(np.argmin(q)))
                total += r
            assert term
            returns.append(total)
        costs[route] = -np.mean(returns)
    assert min(costs.values()) > 32.0  # noise only adds cost to the deterministic optimum
    assert abs(costs["over"] - costs["under"]) / min(costs.values()) < 0.1


@pytest.mark.parametrize(
    ("xy", "summed", "deepest"),
    [((0.45, 0.75), -81.0, -41.0), ((0.4, 0.7), -41.0, -21.0), ((0.2, 0.75), -41.0, -41.0)],
)
def test_overlapping_puddles_add_up_or_count_the_deepest(xy, summed, deepest) -> None:
    assert reward(np.array(xy)) == pytest.approx(summed, abs=1e-9)
    assert reward(np.array(xy), "max") == pytest.approx(deepest, abs=1e-9)
    env = PuddleWorld(start=xy, noise=0.0, overlap="max")
    env.reset(seed=0)
    (x, y), r = env.step(np.int64(0))[:2]  # one move of 0.05: away from the overlap or not
    assert r == pytest.approx(float(reward(np.array([x, y]), "max")), abs=1e-12)
    with pytest.raises(ValueError, match="overlap='min'"):
        PuddleWorld(overlap="min")
