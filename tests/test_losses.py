"""The Double DQN target and loss against hand-computed values, with rigged Q tables."""

import dataclasses
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_peg import paper_reward
from train.config import PRESETS
from train.ddqn import DDQN
from train.losses import ddqn_loss, double_q_target, double_q_td_error, learning_rewards
from train.replay import Batch

# The online net prefers action 1 at s', the target net action 0: Double Q takes the target's
# value of the online net's choice (3.0), not the target's own maximum (10.0).
Q_NEXT_ONLINE = jnp.array([1.0, 5.0, 2.0])
Q_NEXT_TARGET = jnp.array([10.0, 3.0, 7.0])


def huber(x, delta):
    x = abs(x)
    return 0.5 * x * x if x <= delta else delta * (x - 0.5 * delta)


# ------------------------------------------------------------------------------------
# One transition
# ------------------------------------------------------------------------------------
def test_target_takes_the_online_argmax_and_the_target_value():
    y = double_q_target(jnp.float32(0.5), jnp.float32(0.95), Q_NEXT_ONLINE, Q_NEXT_TARGET)
    np.testing.assert_allclose(y, 0.5 + 0.95 * 3.0, rtol=1e-6)


def test_target_after_a_termination_is_the_reward():
    y = double_q_target(jnp.float32(0.5), jnp.float32(0.0), Q_NEXT_ONLINE, Q_NEXT_TARGET)
    np.testing.assert_allclose(y, 0.5, rtol=1e-6)


def test_target_ties_take_the_first_online_maximum():
    y = double_q_target(jnp.float32(0.0), jnp.float32(1.0), jnp.array([2.0, 2.0, 1.0]), jnp.array([4.0, 8.0, 9.0]))
    np.testing.assert_allclose(y, 4.0)


def test_td_error_and_its_gradient_flow_only_through_q():
    q = jnp.array([0.1, 0.2, 0.3])
    args = (jnp.int32(2), jnp.float32(-1.0), jnp.float32(0.9))
    td = double_q_td_error(q, *args, Q_NEXT_ONLINE, Q_NEXT_TARGET)
    np.testing.assert_allclose(td, -1.0 + 0.9 * 3.0 - 0.3, rtol=1e-6)
    grads = jax.grad(double_q_td_error, argnums=(0, 4, 5))(q, *args, Q_NEXT_ONLINE, Q_NEXT_TARGET)
    np.testing.assert_array_equal(grads[0], [0.0, 0.0, -1.0])
    np.testing.assert_array_equal(grads[1], np.zeros(3))
    np.testing.assert_array_equal(grads[2], np.zeros(3))


def test_ranks_are_checked():
    with pytest.raises(AssertionError):
        double_q_target(jnp.zeros(2), jnp.float32(0.9), Q_NEXT_ONLINE, Q_NEXT_TARGET)
    with pytest.raises(AssertionError):
        double_q_td_error(jnp.zeros((1, 3)), jnp.int32(0), 0.0, 0.9, Q_NEXT_ONLINE, Q_NEXT_TARGET)


# ------------------------------------------------------------------------------------
# The batch loss
# ------------------------------------------------------------------------------------
def _batch_inputs():
    q = jnp.array([[0.0, 1.0, 2.0], [0.5, 0.5, 0.5], [3.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    actions = jnp.array([2, 0, 0, 1])
    rewards = jnp.array([1.0, 0.0, -2.0, 100.0])
    discounts = jnp.array([0.9, 0.0, 0.9, 0.9])
    q_next_online = jnp.array([[0.0, 1.0, 0.0], [9.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    q_next_target = jnp.array([[5.0, 2.0, 9.0], [4.0, 4.0, 4.0], [1.0, 1.0, 0.5], [0.0, 7.0, 7.0]])
    # Hand-computed: y = r + discount * q_next_target[argmax q_next_online], td = y - q[a].
    expected_td = np.array([1.0 + 0.9 * 2.0 - 2.0, 0.0 - 0.5, -2.0 + 0.9 * 0.5 - 3.0, 100.0 + 0.9 * 0.0 - 0.0])
    return (q, actions, rewards, discounts, q_next_online, q_next_target), expected_td


@pytest.mark.parametrize("delta", [1.0, 2.5])
def test_loss_is_the_mean_huber_over_unmasked_transitions(delta):
    inputs, expected_td = _batch_inputs()
    weights = jnp.array([1.0, 1.0, 0.0, 1.0])
    loss, td = ddqn_loss(*inputs, weights, huber_delta=delta)
    np.testing.assert_allclose(td, expected_td, rtol=1e-6, atol=1e-6)
    expected = (huber(expected_td[0], delta) + huber(expected_td[1], delta) + huber(expected_td[3], delta)) / 3
    np.testing.assert_allclose(loss, expected, rtol=1e-6)


def test_huber_is_quadratic_inside_delta_and_linear_beyond():
    inputs, expected_td = _batch_inputs()
    np.testing.assert_allclose(np.abs(expected_td), [0.8, 0.5, 4.55, 100.0], rtol=1e-6)
    one_hot = jnp.eye(4)
    losses = [float(ddqn_loss(*inputs, one_hot[i], huber_delta=1.0)[0]) for i in range(4)]
    # |td| = 0.8 and 0.5: quadratic; 4.55 and 100: linear (delta * (|td| - delta / 2)).
    np.testing.assert_allclose(losses[0], 0.5 * 0.8**2, rtol=1e-5)
    np.testing.assert_allclose(losses[1], 0.5 * 0.5**2, rtol=1e-5)
    np.testing.assert_allclose(losses[2], 4.55 - 0.5, rtol=1e-5)
    np.testing.assert_allclose(losses[3], 100.0 - 0.5, rtol=1e-5)
    # Beyond delta the gradient with respect to Q(s, a) is bounded by delta.
    grad = jax.grad(lambda q: ddqn_loss(q, *inputs[1:], one_hot[3], huber_delta=1.0)[0])(inputs[0])
    np.testing.assert_allclose(grad[3], [0.0, -1.0, 0.0], rtol=1e-6)


def test_masked_transitions_change_neither_the_loss_nor_the_gradient():
    inputs, _ = _batch_inputs()
    weights = jnp.array([1.0, 1.0, 0.0, 0.0])

    def loss_of(q, rewards):
        return ddqn_loss(q, inputs[1], rewards, *inputs[3:], weights, huber_delta=1.0)[0]

    poisoned = inputs[2].at[2:].set(1e6)
    np.testing.assert_allclose(loss_of(inputs[0], poisoned), loss_of(inputs[0], inputs[2]), rtol=1e-6)
    grad = jax.grad(loss_of)(inputs[0], poisoned)
    np.testing.assert_array_equal(grad[2:], np.zeros((2, 3)))
    assert np.abs(np.asarray(grad[:2])).sum() > 0


def test_all_masked_batch_has_zero_loss():
    inputs, _ = _batch_inputs()
    loss, _ = ddqn_loss(*inputs, jnp.zeros(4), huber_delta=1.0)
    assert float(loss) == 0.0


# ------------------------------------------------------------------------------------
# DDQN.loss with a rigged network: a Q table indexed by the observation's first pixel
# ------------------------------------------------------------------------------------
class TableNetwork:
    """Q(s) = params["q"][s[..., 0, 0, 0]]: a fixed table per observation id."""

    @staticmethod
    def apply(params, obs):
        return params["q"][obs[..., 0, 0, 0].astype(jnp.int32)]


def _frames(ids):
    return jnp.broadcast_to(jnp.asarray(ids, jnp.uint8)[:, None, None, None], (len(ids), 2, 2, 4))


def test_trainer_loss_with_a_rigged_network():
    config = dataclasses.replace(PRESETS["tiny"], gamma=0.9, huber_delta=1.0)
    rigged = types.SimpleNamespace(config=config, network=TableNetwork(), aux_size=0)
    online = jnp.array(
        [
            [0.0, 1.0, 2.0],  # s of transition 0
            [0.5, 0.25, 0.5],  # s of transition 1
            [3.0, 0.0, 0.0],  # s of transition 2
            [0.0, 0.0, 0.5],  # s of transition 3
            [0.0, 2.0, 0.0],  # s' of transition 0: online argmax 1
            [0.0, 0.0, 9.0],  # s' of transition 1: online argmax 2
            [1.0, 0.0, 0.0],  # s' of transition 2: online argmax 0
            [0.0, 0.0, 1.0],  # s' of transition 3: online argmax 2
        ]
    )
    target = jnp.array([[7.0] * 3] * 4 + [[8.0, 1.5, 9.0], [4.0, 4.0, -1.0], [2.0, 6.0, 6.0], [5.0, 5.0, 0.25]])
    batch = Batch(
        obs=_frames([0, 1, 2, 3]),
        action=jnp.array([2, 1, 0, 2], jnp.int32),
        reward=jnp.array([1.0, -0.5, 1.0, 0.0]),  # the learner's rewards, as the rollout stored them
        terminated=jnp.array([False, True, False, False]),
        next_obs=_frames([4, 5, 6, 7]),
        valid=jnp.array([True, True, False, True]),
        discount=jnp.array([0.9, 0.0, 0.9, 0.9]),  # gamma (1 - terminated): one-step samples
        aux=jnp.zeros((4, 0)),  # the tiny preset has no auxiliary loss
    )
    key = jax.random.PRNGKey(0)  # the tiny preset augments nothing: the key changes nothing
    loss, q_mean = DDQN.loss(rigged, {"q": online}, {"q": target}, batch, key)
    td = np.array(
        [
            1.0 + 0.9 * 1.5 - 2.0,  # the target's value of the online argmax 1
            -0.5 + 0.0 * -1.0 - 0.25,  # terminated: no bootstrap
            0.0 + 0.9 * 0.25 - 0.5,  # transition 2 is masked (a reset step)
        ]
    )
    np.testing.assert_allclose(loss, np.mean([huber(x, 1.0) for x in td]), rtol=1e-6)
    np.testing.assert_allclose(q_mean, np.mean(online[:4]), rtol=1e-6)

    # The gradient reaches only Q(s, a) of unmasked transitions: the online net's values at s'
    # choose the action but are not trained, and the target net gets no gradient at all.
    grads = jax.grad(lambda p, t: DDQN.loss(rigged, p, t, batch, key)[0], argnums=(0, 1))({"q": online}, {"q": target})
    expected = np.zeros((8, 3))
    for row, action, error in ((0, 2, td[0]), (1, 1, td[1]), (3, 2, td[2])):
        expected[row, action] = -error / 3  # d huber / d q = -td where |td| < delta; 3 unmasked
    np.testing.assert_allclose(grads[0]["q"], expected, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(grads[1]["q"], np.zeros((8, 3)))


# ---------------------------------------------------------------------------------------
# The reward the learner sees
# ---------------------------------------------------------------------------------------
def _learn(reward, switch=False, distance_gain=0.0, angle_gain=0.0, terminated=False, **overrides):
    options = dict(mask_wall_switches=True, reward_clip=100.0, reward_transform="paper", reward_scale=1.0)
    config = dataclasses.replace(PRESETS["tiny"], **(options | overrides))
    reward = jnp.asarray(reward, jnp.float32)
    args = [jnp.broadcast_to(jnp.asarray(x), reward.shape) for x in (switch, distance_gain, angle_gain, terminated)]
    return np.asarray(learning_rewards(config, reward, *args))


def test_signed_sqrt_recovers_the_progress_of_eq_1():
    d_t = np.array([20.0, 15.0, 30.0, 12.0])
    d_next = np.array([14.0, 21.0, 22.0, 11.0])
    raw = paper_reward(d_t, d_next, np.zeros(4), np.zeros(4))
    np.testing.assert_allclose(_learn(raw, reward_transform="signed_sqrt"), d_t - d_next, rtol=1e-6)
    np.testing.assert_allclose(_learn(raw, reward_transform="paper"), raw, rtol=1e-6)


def test_eq_1_pays_for_a_loop_and_signed_sqrt_does_not():
    # Three 6 mm steps away from the grasp point, then two 9 mm steps back to the start.
    d = np.array([40.0, 46.0, 52.0, 58.0, 49.0, 40.0])
    raw = paper_reward(d[:-1], d[1:], np.zeros(5), np.zeros(5))
    assert raw.sum() == pytest.approx(-108 + 162)
    assert _learn(raw, reward_transform="signed_sqrt").sum() == pytest.approx(0.0, abs=1e-4)


def test_signed_sqrt_pays_for_a_loop_across_d_threshold_and_progress_does_not():
    # Out of d_threshold while turning away from the wall (scored by distance), back in while
    # turning towards it (scored by angle): Eq. 1 and its square root both pay for the loop.
    d = np.array([8.0, 12.0, 8.0])
    angle = np.array([30.0, 40.0, 30.0])
    raw = paper_reward(d[:-1], d[1:], angle[:-1], angle[1:])
    signed_sqrt = _learn(raw, reward_transform="signed_sqrt")
    np.testing.assert_allclose(signed_sqrt, [-4.0, 10.0], rtol=1e-6)
    progress = _learn(raw, distance_gain=d[:-1] - d[1:], angle_gain=angle[:-1] - angle[1:], reward_transform="progress")
    np.testing.assert_allclose(progress, [-4.0 - 0.5 * 10.0, 4.0 + 0.5 * 10.0], rtol=1e-6)
    assert progress.sum() == pytest.approx(0.0, abs=1e-5)


def test_progress_is_the_potential_difference_plus_the_success_bonus():
    out = _learn(
        [50.0, -3.0],  # Eq. 1 plays no part
        distance_gain=[2.0, -1.0],
        angle_gain=[10.0, 0.0],
        terminated=[True, False],
        reward_transform="progress",
        angle_weight=0.25,
        success_bonus=7.0,
        reward_scale=0.1,
    )
    np.testing.assert_allclose(out, [0.1 * (2.0 + 2.5 + 7.0), 0.1 * -1.0], rtol=1e-6)


def test_wall_switches_are_masked_then_clipped_then_scaled():
    out = _learn([4900.0, 4900.0, -50.0], switch=[True, False, False], reward_scale=0.01)
    np.testing.assert_allclose(out, [0.0, 1.0, -0.5], rtol=1e-6)
    unmasked = _learn([4900.0], switch=[True], mask_wall_switches=False, reward_clip=None)
    np.testing.assert_allclose(unmasked, [4900.0])
    with pytest.raises(ValueError, match="reward_transform"):
        dataclasses.replace(PRESETS["tiny"], reward_transform="cube")
