import math

import numpy as np
import pytest

from nfarm.world.task import COLLISION, JOINT_LIMIT, KELLY1996, RUNNING, SUCCESS, Task, segment_distance

T = KELLY1996


@pytest.mark.parametrize(
    ("theta", "expected"),
    [
        ((0.0, 0.0, 0.0), [(0, 0), (1.0, 0), (1.8, 0), (2.4, 0)]),
        ((math.pi / 2, 0.0, 0.0), [(0, 0), (0, 1.0), (0, 1.8), (0, 2.4)]),
        ((0.0, math.pi / 2, 0.0), [(0, 0), (1.0, 0), (1.0, 0.8), (1.0, 1.4)]),
        ((0.0, math.pi / 2, -math.pi / 2), [(0, 0), (1.0, 0), (1.0, 0.8), (1.6, 0.8)]),
        ((math.pi, math.pi / 2, math.pi / 2), [(0, 0), (-1.0, 0), (-1.0, -0.8), (-0.4, -0.8)]),
    ],
)
def test_fkine_hand_worked(theta, expected):
    np.testing.assert_allclose(T.fkine_all(np.array(theta)), expected, atol=1e-12)


def test_batch_equals_single(rng):
    theta = rng.uniform(T.qlim[:, 0], T.qlim[:, 1], size=(50, 3))
    obstacle = rng.uniform(-2, 2, size=(50, 2))
    batch = T.clearance(theta, obstacle)
    single = [T.clearance(theta[i], obstacle[i]) for i in range(50)]
    np.testing.assert_array_equal(batch, single)
    np.testing.assert_array_equal(T.fkine(theta[7]), T.fkine(theta)[7])


def test_links_keep_their_lengths(rng):
    points = T.fkine_all(rng.uniform(-3, 3, size=(100, 3)))
    lengths = np.linalg.norm(np.diff(points, axis=-2), axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to([1.0, 0.8, 0.6], lengths.shape))


def test_jacobian_matches_finite_differences(rng):
    theta = rng.uniform(-2, 2, size=3)
    h = 1e-6
    numeric = np.stack([(T.fkine(theta + h * e) - T.fkine(theta - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
    np.testing.assert_allclose(T.jacobian(theta), numeric, atol=1e-8)


def test_segment_distance_cases():
    a, b = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    assert segment_distance(np.array([0.5, 0.3]), a, b) == pytest.approx(0.3)
    assert segment_distance(np.array([2.0, 0.0]), a, b) == pytest.approx(1.0)  # beyond the tip
    assert segment_distance(np.array([-0.3, 0.4]), a, b) == pytest.approx(0.5)  # behind the base


def test_one_segment_geometry_for_numpy_torch_and_the_kernels():
    """task.nearest_on_segment is the one array copy (NumPy, and torch for the ONNX graph); the
    kernels' scalar copy gives the same numbers bit for bit, torch's to its square root's rounding."""
    import torch

    from nfarm.world.geometry_kernels import nearest_on_segment as scalar
    from nfarm.world.task import nearest_on_segment

    rng = np.random.default_rng(0)
    p, a, b = rng.normal(size=(3, 500, 2))
    b[:5] = a[:5]  # degenerate segments: the distance to the point a
    nearest, distance = nearest_on_segment(p, a, b)
    np.testing.assert_array_equal(distance[:5], np.linalg.norm(p[:5] - a[:5], axis=-1))
    kernel = np.array([scalar(*p[k], *a[k], *b[k]) for k in range(len(p))])
    np.testing.assert_array_equal(kernel, np.column_stack([nearest, distance]))
    near_t, dist_t = nearest_on_segment(*(torch.from_numpy(x) for x in (p, a, b)), xp=torch)
    np.testing.assert_array_equal(near_t.numpy(), nearest)
    np.testing.assert_allclose(dist_t.numpy(), distance, rtol=1e-15, atol=0)


def test_contact_touching_missing_and_tip_inside():
    theta = np.zeros(3)  # arm along the x axis up to (2.4, 0)
    assert T.touches(theta, np.array([1.5, 0.19]))  # link 2 passes within 0.19 < r
    assert not T.touches(theta, np.array([1.5, 0.2000001]))  # just missing
    assert not T.touches(theta, np.array([1.5, 0.2]))  # exactly r: "< r_o" is contact, "= r_o" is not
    assert T.touches(theta, np.array([2.5, 0.0]))  # the end-effector tip inside the disk
    assert not T.touches(theta, np.array([2.61, 0.0]))  # the tip just outside


def test_outcome_rules_and_their_order():
    goal = np.array([2.4, 0.0])
    obstacle = np.array([5.0, 5.0])
    assert T.judge(np.zeros(3), obstacle, goal) == SUCCESS
    assert T.judge(np.zeros(3), obstacle, goal + [0, 0.05]) == SUCCESS  # on the tolerance circle
    assert T.judge(np.zeros(3), obstacle, goal + [0, 0.0501]) == RUNNING
    # touching the obstacle while at the goal: collision comes first
    assert T.judge(np.zeros(3), np.array([1.5, 0.1]), goal) == COLLISION
    # beyond a joint limit while touching and at the goal: joint_limit comes first
    beyond = np.array([-1e-9, 0.0, 0.0])
    assert T.judge(beyond, np.array([1.5, 0.1]), T.fkine(beyond)) == JOINT_LIMIT
    assert T.judge(np.array([0.0, 5 * np.pi / 6, 0.0]), obstacle, goal) != JOINT_LIMIT  # the limit itself is allowed
    assert T.judge(np.array([0.0, 0.0, -5 * np.pi / 6 - 1e-12]), obstacle, goal) == JOINT_LIMIT


def test_observation_round_trip(rng):
    theta = rng.uniform(T.qlim[:, 0], T.qlim[:, 1], size=(20, 3))
    o, g = rng.uniform(-2, 2, size=(20, 2)), rng.uniform(-2, 2, size=(20, 2))
    obs = T.observe(theta, o, g)
    assert obs.shape == (20, 7)
    np.testing.assert_allclose(obs[:, 3:5], o - T.fkine(theta))
    back = T.world_from_obs(obs)
    np.testing.assert_allclose(back[1], o, atol=1e-12)
    np.testing.assert_allclose(back[2], g, atol=1e-12)


def test_task_validates_its_settings():
    with pytest.raises(ValueError):
        Task(qlim=np.array([[1.0, 0.0], [0, 1], [0, 1]]))
