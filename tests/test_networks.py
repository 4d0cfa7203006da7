"""The Q-network: both convolution implementations compute one function of one set of
parameters, bfloat16 stays close to float32, and the FLOP count agrees with XLA's."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train.config import PRESETS, SMALL_NETWORK, NetworkConfig
from train.networks import QNetwork, forward_flops

ODD = NetworkConfig(conv_features=(8, 16, 8), conv_kernels=(6, 4, 3), conv_strides=(3, 2, 1), hidden=16)


def _frames(shape, seed=0):
    return jax.random.randint(jax.random.PRNGKey(seed), shape, 0, 256).astype(jnp.uint8)


@pytest.mark.parametrize(
    "config, shape",
    [
        (NetworkConfig(), (5, 64, 64, 4)),  # Nature DQN's network, the default
        (SMALL_NETWORK, (5, 64, 64, 4)),  # the cpu and gpu-sample-rich presets' network
        (ODD, (2, 3, 67, 61, 4)),  # sizes the strides do not divide, two batch axes
        (ODD, (67, 61, 4)),  # no batch axis
    ],
)
@pytest.mark.parametrize("conv_impl", ["space_to_depth", "im2col"])
def test_other_convolutions_are_the_direct_convolution(config, shape, conv_impl):
    frames = _frames(shape)
    direct = QNetwork(config, 27)
    params = direct.init(jax.random.PRNGKey(1), frames)
    blocked = QNetwork(dataclasses.replace(config, conv_impl=conv_impl), 27)
    # Same parameter tree and the same initial values: checkpoints serve either implementation.
    assert jax.tree.structure(blocked.init(jax.random.PRNGKey(1), frames)) == jax.tree.structure(params)
    for a, b in zip(jax.tree.leaves(blocked.init(jax.random.PRNGKey(1), frames)), jax.tree.leaves(params), strict=True):
        np.testing.assert_array_equal(a, b)
    expected = direct.apply(params, frames)
    assert expected.shape == (*shape[:-3], 27)
    np.testing.assert_allclose(blocked.apply(params, frames), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("conv_impl", ["space_to_depth", "im2col"])
def test_other_convolutions_gradients_match(conv_impl):
    frames = _frames((4, 64, 64, 4))
    direct, blocked = QNetwork(NetworkConfig(), 27), QNetwork(NetworkConfig(conv_impl=conv_impl), 27)
    params = direct.init(jax.random.PRNGKey(2), frames)

    def grads(network):
        return jax.grad(lambda p: jnp.sum(network.apply(p, frames) ** 2))(params)

    for a, b in zip(jax.tree.leaves(grads(blocked)), jax.tree.leaves(grads(direct)), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("conv_impl", ["direct", "space_to_depth", "im2col"])
def test_bfloat16_computes_close_to_float32_with_float32_parameters(conv_impl):
    frames = _frames((16, 64, 64, 4))
    reference = QNetwork(NetworkConfig(), 27)
    params = reference.init(jax.random.PRNGKey(3), frames)
    mixed = QNetwork(NetworkConfig(dtype="bfloat16", conv_impl=conv_impl), 27)
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree.leaves(mixed.init(jax.random.PRNGKey(3), frames)))
    q, expected = mixed.apply(params, frames), reference.apply(params, frames)
    assert q.dtype == jnp.float32
    # bfloat16 keeps 8 bits of mantissa: about 0.4% per rounding, a few roundings deep.
    scale = float(jnp.max(jnp.abs(expected)))
    assert 0 < float(jnp.max(jnp.abs(q - expected))) < 0.02 * scale


def test_dueling_head_splits_value_and_advantage():
    frames = _frames((5, 32, 32, 4))
    config = NetworkConfig(conv_features=(8, 8), conv_kernels=(4, 3), conv_strides=(2, 2), hidden=16, dueling=True)
    network = QNetwork(config, 27)
    params = network.init(jax.random.PRNGKey(4), frames)
    q = network.apply(params, frames)
    assert q.shape == (5, 27) and {"Value", "Advantage"} <= set(params["params"])
    # The mean over actions is the value head: Q - mean(Q) is the centred advantage.
    hidden = network.apply(params, frames, capture_intermediates=True, mutable=["intermediates"])[1]
    dense = hidden["intermediates"]["Dense_0"]["__call__"][0]
    value = jax.nn.relu(dense) @ params["params"]["Value"]["kernel"] + params["params"]["Value"]["bias"]
    np.testing.assert_allclose(q.mean(axis=-1), value[:, 0], rtol=1e-5, atol=1e-5)


def test_global_pool_reads_a_feature_wherever_it_is():
    """The dense layer's extra inputs are each channel's maximum over the image: a bright dot
    moved across a dark image changes the flattened map but not these."""
    config = NetworkConfig(conv_features=(4, 4), conv_kernels=(4, 3), conv_strides=(2, 2), hidden=8, global_pool=True)
    network = QNetwork(config, 27)
    frames = np.zeros((2, 32, 32, 4), np.uint8)
    frames[0, 8:10, 8:10], frames[1, 20:22, 20:22] = 255, 255  # the same dot, elsewhere (same stride phase)
    params = network.init(jax.random.PRNGKey(6), frames)
    # 32 -> 15 -> 7: a 7x7x4 map flattened, plus 4 maxima.
    assert params["params"]["Dense_0"]["kernel"].shape == (7 * 7 * 4 + 4, 8)
    hidden = network.apply(params, frames, capture_intermediates=True, mutable=["intermediates"])[1]
    conv = jax.nn.relu(hidden["intermediates"]["Conv_1"]["__call__"][0])
    pooled = conv.max(axis=(1, 2))
    np.testing.assert_allclose(pooled[0], pooled[1], rtol=1e-6)
    assert not np.allclose(conv[0], conv[1])
    dense = hidden["intermediates"]["Dense_0"]["__call__"][0]
    kernel, bias = params["params"]["Dense_0"]["kernel"], params["params"]["Dense_0"]["bias"]
    inputs = jnp.concatenate([conv.reshape(2, -1), pooled], axis=-1)
    np.testing.assert_allclose(dense, inputs @ kernel + bias, rtol=1e-5, atol=1e-6)
    flops = forward_flops(config, 32, 4, 27)
    assert flops - forward_flops(dataclasses.replace(config, global_pool=False), 32, 4, 27) == 2 * 4 * 8


def test_layer_norm_makes_the_initial_network_blind_to_brightness():
    # At initialisation the biases are zero, so with LayerNorm after each layer halving every
    # pixel changes nothing; without it the values halve too.
    frames = (_frames((3, 32, 32, 4)) // 2) * 2
    config = NetworkConfig(conv_features=(8, 8), conv_kernels=(4, 3), conv_strides=(2, 2), hidden=16)
    for layer_norm in (True, False):
        network = QNetwork(dataclasses.replace(config, layer_norm=layer_norm), 27)
        params = network.init(jax.random.PRNGKey(5), frames)
        full, half = network.apply(params, frames), network.apply(params, frames // 2)
        if layer_norm:
            np.testing.assert_allclose(half, full, rtol=1e-3, atol=1e-4)
        else:
            np.testing.assert_allclose(half, 0.5 * full, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("config", [NetworkConfig(), PRESETS["tiny"].network, PRESETS["cpu"].network])
def test_forward_flops_against_xla_cost_analysis(config):
    size = 64 if config.conv_kernels[0] == 8 else 32
    network = QNetwork(dataclasses.replace(config, conv_impl="direct"), 27)  # XLA counts its convolutions
    frames = jnp.zeros((8, size, size, 4), jnp.uint8)
    params = network.init(jax.random.PRNGKey(0), frames)
    analysis = jax.jit(network.apply).lower(params, frames).compile().cost_analysis()
    analysis = analysis[0] if isinstance(analysis, list) else analysis
    xla = analysis["flops"] / 8
    ours = forward_flops(config, size, 4, 27)
    # XLA also counts biases, ReLUs and the input's scaling: a few percent more.
    assert ours <= xla <= 1.06 * ours


def test_forward_flops_by_hand():
    # 15x15x32 from 8x8x4, 6x6x64 from 4x4x32, 4x4x64 from 3x3x64, 1024 -> 512 -> 27; 2 per MAC.
    by_hand = 2 * (15 * 15 * 32 * 8 * 8 * 4 + 6 * 6 * 64 * 4 * 4 * 32 + 4 * 4 * 64 * 3 * 3 * 64 + 1024 * 512 + 512 * 27)
    assert forward_flops(NetworkConfig(), 64, 4, 27) == by_hand == 8_301_568


@pytest.mark.parametrize(
    "field, value, message",
    [("dtype", "float16", "dtype: 'float16'"), ("conv_impl", "fft", "conv_impl: 'fft'")],
)
def test_bad_network_options_are_named(field, value, message):
    with pytest.raises(ValueError, match=message):
        NetworkConfig(**{field: value})
