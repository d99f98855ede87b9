"""Property-based tests (hypothesis) of the task's geometry, the membership functions and the sampler."""

import math

import numpy as np
from contract import outcome_of
from hypothesis import given, settings
from hypothesis import strategies as st

from nfarm.control.fuzzy import centroid, concentrated_centres, local_centroid, triangular, uniform_centres
from nfarm.world.scenarios import GOAL_OBSTACLE_GAP, START_GOAL_GAP, sample_scenarios
from nfarm.world.task import COLLISION, JOINT_LIMIT, KELLY1996, OUTCOMES, RUNNING, SUCCESS

T = KELLY1996
FAST = settings(max_examples=60, deadline=None)
angle = st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False)
thetas = st.tuples(angle, angle, angle).map(np.array)
inside = st.tuples(*(st.floats(lo, hi) for lo, hi in T.qlim)).map(np.array)
coord = st.floats(-3.0, 3.0, allow_nan=False)
points = st.tuples(coord, coord).map(np.array)


@FAST
@given(thetas)
def test_links_keep_their_lengths_and_the_hand_stays_within_reach(theta):
    p = T.fkine_all(theta)
    np.testing.assert_allclose(np.linalg.norm(np.diff(p, axis=0), axis=1), T.link_lengths, rtol=1e-12)
    np.testing.assert_array_equal(p[0], [0.0, 0.0])
    assert np.linalg.norm(T.fkine(theta)) <= T.reach + 1e-12


@FAST
@given(st.lists(thetas, min_size=1, max_size=8))
def test_a_batch_equals_its_rows_one_by_one(rows):
    batch = np.stack(rows)
    obstacle = np.array([1.5, 0.5])
    for k, theta in enumerate(rows):
        np.testing.assert_array_equal(T.fkine_all(batch)[k], T.fkine_all(theta))
        np.testing.assert_array_equal(T.jacobian(batch)[k], T.jacobian(theta))
        assert T.clearance(batch, obstacle)[k] == T.clearance(theta, obstacle)


@FAST
@given(thetas)
def test_the_jacobian_is_the_derivative_of_the_hand(theta):
    h = 1e-6
    numeric = np.stack([(T.fkine(theta + h * e) - T.fkine(theta - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(T.jacobian(theta), numeric, atol=1e-7)


@FAST
@given(thetas, points)
def test_contact_agrees_with_dense_sampling_of_the_links(theta, obstacle):
    p = T.fkine_all(theta)
    n = 2001  # points per link; the longest link (1 m) is sampled every 0.5 mm
    s = np.linspace(0.0, 1.0, n)[:, None]
    dense = np.concatenate([p[i] + s * (p[i + 1] - p[i]) for i in range(3)])
    sampled = np.linalg.norm(dense - obstacle, axis=1).min()
    exact = T.clearance(theta, obstacle)
    assert exact <= sampled + 1e-12 and sampled - exact <= 0.5 * max(T.link_lengths) / (n - 1) + 1e-12
    gap = 0.5 * max(T.link_lengths) / (n - 1)
    if abs(exact - T.obstacle_radius) > gap:
        assert bool(T.touches(theta, obstacle)) == bool(sampled < T.obstacle_radius)


n_sets = st.integers(2, 21)


@st.composite
def partitions(draw):
    """Uniform, concentrated or arbitrary increasing centres from 0 to 1."""
    n = draw(n_sets)
    kind = draw(st.sampled_from(["uniform", "concentrated", "random"]))
    if kind == "uniform":
        return uniform_centres(n)
    if kind == "concentrated":
        return concentrated_centres(n)
    gaps = np.array(draw(st.lists(st.floats(0.01, 1.0), min_size=n - 1, max_size=n - 1)))
    return np.concatenate([[0.0], np.cumsum(gaps) / gaps.sum()])


@FAST
@given(partitions(), st.lists(st.floats(-0.5, 1.5, allow_nan=False), min_size=1, max_size=20))
def test_memberships_are_a_partition_of_unity(centres, xs):
    mu = triangular(np.array(xs)[:, None], centres[None])
    assert mu.shape == (len(xs), 1, len(centres))
    assert np.all((mu >= 0) & (mu <= 1))
    np.testing.assert_allclose(mu.sum(axis=-1), 1.0, rtol=0, atol=1e-12)
    assert np.all((mu > 0).sum(axis=-1) <= 2), "at most two neighbouring sets hold a value"


@FAST
@given(partitions(), st.lists(st.floats(0.0, 1.0), min_size=1, max_size=20))
def test_the_centroid_of_a_fuzzified_value_returns_it(centres, xs):
    x = np.array(xs)[:, None]
    mu = triangular(x, centres[None])
    np.testing.assert_allclose(centroid(mu, centres[None]), x, atol=1e-12)
    np.testing.assert_allclose(local_centroid(mu, centres[None]), x, atol=1e-12)


@FAST
@given(st.one_of(thetas, inside), points, points)
def test_judge_follows_task_md_rules_in_order(theta, obstacle, goal):
    """nfarm's batched judge agrees with the independent scalar reading in tests/contract.py."""
    expected = outcome_of(theta.tolist(), obstacle.tolist(), goal.tolist())
    code = int(T.judge(theta, obstacle, goal))
    assert (OUTCOMES[code] if code != RUNNING else None) == expected


@FAST
@given(inside, st.floats(0.0, 0.19))
def test_joint_limit_beats_collision_beats_success(theta, depth):
    hand = T.fkine(theta)
    on_hand = hand + np.array([depth, 0.0])  # the obstacle touches the hand, which is on the goal
    assert T.judge(theta, on_hand, hand) == COLLISION
    assert T.judge(theta, hand + np.array([5.0, 5.0]), hand) == SUCCESS
    beyond = theta.copy()
    beyond[0] = T.qlim[0, 1] + 1e-9
    assert T.judge(beyond, T.fkine(beyond) + [depth, 0.0], T.fkine(beyond)) == JOINT_LIMIT


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 12))
def test_the_sampler_keeps_task_md_constraints(seed, n):
    sc = sample_scenarios(n, rng=np.random.default_rng(seed))
    rho_o, rho_g = np.linalg.norm(sc.obstacle, axis=1), np.linalg.norm(sc.goal, axis=1)
    assert np.all((rho_o >= 1.25 - 1e-12) & (rho_o <= 2.2 + 1e-12) & (sc.obstacle[:, 1] >= 0))
    assert np.all((rho_g >= 0.4 - 1e-12) & (rho_g <= 2.3 + 1e-12) & (sc.goal[:, 1] >= 0))
    assert np.all(np.linalg.norm(sc.goal - sc.obstacle, axis=1) >= T.obstacle_radius + GOAL_OBSTACLE_GAP)
    assert np.all(T.within_limits(sc.theta0)) and not np.any(T.touches(sc.theta0, sc.obstacle))
    assert np.all(np.linalg.norm(T.fkine(sc.theta0) - sc.goal, axis=1) >= START_GOAL_GAP)
    again = sample_scenarios(n, rng=np.random.default_rng(seed))
    np.testing.assert_array_equal(again.theta0, sc.theta0)
    np.testing.assert_array_equal(again.goal, sc.goal)
