"""The Q-network: uint8 frame stacks in, one value per discrete action out."""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from train.config import NetworkConfig


class QNetwork(nn.Module):
    """A Nature-DQN-like Q-network on stacked grayscale frames.

    Input: (..., height, width, frame_stack) uint8; scaled to [0, 1] inside.
    Output: (..., num_actions) float32 action values.
    """

    config: NetworkConfig
    num_actions: int

    @nn.compact
    def __call__(self, frames):
        x = frames.astype(jnp.float32) / 255.0
        cfg = self.config
        for features, kernel, stride in zip(cfg.conv_features, cfg.conv_kernels, cfg.conv_strides, strict=True):
            x = nn.relu(nn.Conv(features, (kernel, kernel), (stride, stride), padding="VALID")(x))
        x = x.reshape((*x.shape[:-3], -1))
        x = nn.relu(nn.Dense(cfg.hidden)(x))
        return nn.Dense(self.num_actions)(x)
