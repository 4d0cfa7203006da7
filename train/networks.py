"""The Q-network: uint8 frame stacks in, one value per discrete action out."""

from __future__ import annotations

import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from train.config import NetworkConfig


class _ValidConv(nn.Module):
    """The fields and parameters of `nn.Conv(features, (kernel, kernel), (stride, stride),
    padding="VALID")`, for the implementations below that compute the same function."""

    features: int
    kernel: int
    stride: int
    dtype: jnp.dtype = jnp.float32

    def conv_params(self, channels: int) -> tuple[jax.Array, jax.Array]:
        """The (kernel, kernel, channels, features) kernel and the bias, as `nn.Conv` names and initialises them."""
        shape = (self.kernel, self.kernel, channels, self.features)
        kernel = self.param("kernel", nn.initializers.lecun_normal(), shape, jnp.float32)
        return kernel, self.param("bias", nn.initializers.zeros_init(), (self.features,), jnp.float32)


class SpaceToDepthConv(_ValidConv):
    """A VALID convolution whose stride divides its kernel, run as a stride-1 convolution.

    The input's stride x stride blocks become channels, and the (kernel, kernel, in, out)
    kernel is regrouped to (kernel/stride, kernel/stride, stride*stride*in, out): the same
    function of the same parameters as `nn.Conv(features, (kernel, kernel), (stride, stride),
    padding="VALID")`, and the same parameter names, shapes and initialisers. A first layer with
    few input channels (4 frames) then feeds the matrix units with stride^2 times as many.
    """

    @nn.compact
    def __call__(self, x):
        k, s = self.kernel, self.stride
        channels = x.shape[-1]
        kernel, bias = self.conv_params(channels)
        batch_shape, (height, width) = x.shape[:-3], x.shape[-3:-1]
        out_h, out_w = (height - k) // s + 1, (width - k) // s + 1
        # Output row i reads input rows s*i .. s*i + k - 1, that is blocks i .. i + k/s - 1.
        used_h, used_w = s * (out_h - 1) + k, s * (out_w - 1) + k
        x = x.reshape((-1, height, width, channels))[:, :used_h, :used_w]
        x = x.reshape(-1, used_h // s, s, used_w // s, s, channels).transpose(0, 1, 3, 2, 4, 5)
        x = x.reshape(-1, used_h // s, used_w // s, s * s * channels)
        kernel = kernel.reshape(k // s, s, k // s, s, channels, self.features).transpose(0, 2, 1, 3, 4, 5)
        kernel = kernel.reshape(k // s, k // s, s * s * channels, self.features)
        y = jax.lax.conv_general_dilated(
            x.astype(self.dtype),
            kernel.astype(self.dtype),
            window_strides=(1, 1),
            padding="VALID",
            dimension_numbers=("NHWC", "HWIO", "NHWC"),
        )
        y = y + bias.astype(self.dtype)
        return y.reshape((*batch_shape, out_h, out_w, self.features))


class Im2colConv(_ValidConv):
    """A VALID convolution as one matrix product: the same function and parameters as `nn.Conv`.

    The k x k strided slices of the input (one per kernel offset) are laid side by side, so each
    output pixel's receptive field becomes a row of k*k*channels values, multiplied by the
    kernel reshaped to (k*k*channels, features). XLA's CPU backend runs the product (and its
    gradient: slices and their transposes) far faster than its convolutions. The network's
    first layer, on the frames, is a `FrameConv`.
    """

    @nn.compact
    def __call__(self, x):
        k, s = self.kernel, self.stride
        channels = x.shape[-1]
        kernel, bias = self.conv_params(channels)
        patches = _patches(x.astype(self.dtype), k, s)
        y = patches @ kernel.reshape(k * k * channels, self.features).astype(self.dtype)
        return y + bias.astype(self.dtype)


class FrameConv(_ValidConv):
    """The first convolution of the `im2col` network, on the uint8 frames themselves.

    The same function and parameters as `nn.Conv` on `frames / 255`. Its forward pass is XLA's
    convolution, faster than building the patches, which the passes that take no gradient (the
    bootstrap's two) then never build; its gradient is the patches' product with the output's
    (the frames get none: they are data).
    """

    @nn.compact
    def __call__(self, frames):
        kernel, bias = self.conv_params(frames.shape[-1])
        y = _scaled_frame_conv(frames, kernel.astype(self.dtype), self.stride)
        return y + bias.astype(self.dtype)


def _patches(x, k: int, s: int):
    """(..., out_h, out_w, k*k*channels): each output pixel's k x k receptive field as a row, in
    (i, j, channel) order, the order of a (k, k, channels, features) kernel's first three axes."""
    height, width = x.shape[-3:-1]
    out_h, out_w = (height - k) // s + 1, (width - k) // s + 1
    columns = [
        x[..., i : i + s * (out_h - 1) + 1 : s, j : j + s * (out_w - 1) + 1 : s, :] for i in range(k) for j in range(k)
    ]
    return jnp.concatenate(columns, axis=-1)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _scaled_frame_conv(frames, kernel, stride: int):
    """VALID convolution of `frames / 255` (uint8, (..., H, W, C)) with a (k, k, C, F) kernel."""
    batch_shape, image_shape = frames.shape[:-3], frames.shape[-3:]
    y = jax.lax.conv_general_dilated(
        frames.reshape(-1, *image_shape).astype(kernel.dtype),
        kernel,
        window_strides=(stride, stride),
        padding="VALID",
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
    )
    return (y / 255).reshape(*batch_shape, *y.shape[1:])


def _scaled_frame_conv_fwd(frames, kernel, stride):
    return _scaled_frame_conv(frames, kernel, stride), (frames, kernel)


def _scaled_frame_conv_bwd(stride, residuals, grad_out):
    frames, kernel = residuals
    k, _, channels, features = kernel.shape
    patches = _patches(frames, k, stride).astype(kernel.dtype).reshape(-1, k * k * channels)
    grad_kernel = (patches.T @ grad_out.reshape(-1, features).astype(kernel.dtype)) / 255
    no_grad_frames = np.zeros(frames.shape, jax.dtypes.float0)
    return no_grad_frames, grad_kernel.reshape(kernel.shape)


_scaled_frame_conv.defvjp(_scaled_frame_conv_fwd, _scaled_frame_conv_bwd)


def _conv(cfg: NetworkConfig, features: int, kernel: int, stride: int, dtype, name: str) -> nn.Module:
    """One convolution of the torso, in the configured implementation (one parameter tree for all)."""
    if cfg.conv_impl == "im2col":
        return Im2colConv(features, kernel, stride, dtype=dtype, name=name)
    if cfg.conv_impl == "space_to_depth" and stride > 1 and kernel % stride == 0:
        return SpaceToDepthConv(features, kernel, stride, dtype=dtype, name=name)
    return nn.Conv(features, (kernel, kernel), (stride, stride), padding="VALID", dtype=dtype, name=name)


class QNetwork(nn.Module):
    """A Nature-DQN-like Q-network on stacked grayscale frames.

    Input: (..., height, width, frame_stack) uint8; scaled to [0, 1] inside.
    Output: (..., num_actions) float32 action values. The layers compute in `config.dtype`;
    the parameters are float32 whatever it is, so one set of parameters serves both. With
    `layer_norm`, each layer is normalised before its ReLU; with `dueling`, Q = V + A - mean(A);
    with `global_pool`, the dense layer also reads each channel's maximum over the image.
    """

    config: NetworkConfig
    num_actions: int
    aux_outputs: int = 0
    """Outputs of an auxiliary linear head on the dense layer (0: none; see `train.auxiliary`)."""

    @nn.compact
    def __call__(self, frames, with_aux: bool = False):
        """Action values, or (action values, auxiliary outputs) with `with_aux`."""
        cfg = self.config
        dtype = jnp.dtype(cfg.dtype)
        on_frames = cfg.conv_impl == "im2col" and jnp.issubdtype(frames.dtype, jnp.integer)
        x = frames if on_frames else frames.astype(dtype) / 255.0
        layers = zip(cfg.conv_features, cfg.conv_kernels, cfg.conv_strides, strict=True)
        for index, (features, kernel, stride) in enumerate(layers):
            name = f"Conv_{index}"
            if index == 0 and on_frames:
                x = FrameConv(features, kernel, stride, dtype=dtype, name=name)(x)
            else:
                x = _conv(cfg, features, kernel, stride, dtype, name=name)(x)
            if cfg.layer_norm:  # over the whole feature map: per pixel it would erase the contrast
                x = nn.LayerNorm(reduction_axes=(-3, -2, -1), feature_axes=-1, dtype=dtype, name=f"ConvNorm_{index}")(x)
            x = nn.relu(x)
        flat = x.reshape((*x.shape[:-3], -1))
        if cfg.global_pool:
            flat = jnp.concatenate([flat, jnp.max(x, axis=(-3, -2))], axis=-1)
        x = nn.Dense(cfg.hidden, dtype=dtype)(flat)
        if cfg.layer_norm:
            x = nn.LayerNorm(dtype=dtype, name="DenseNorm")(x)
        x = nn.relu(x)
        if not cfg.dueling:
            q = nn.Dense(self.num_actions, dtype=dtype)(x).astype(jnp.float32)
        else:
            value = nn.Dense(1, dtype=dtype, name="Value")(x)
            advantage = nn.Dense(self.num_actions, dtype=dtype, name="Advantage")(x)
            q = (value + advantage - jnp.mean(advantage, axis=-1, keepdims=True)).astype(jnp.float32)
        if not with_aux:
            return q
        return q, nn.Dense(self.aux_outputs, dtype=dtype, name=AUX_HEAD)(x).astype(jnp.float32)


AUX_HEAD = "Aux"
"""Name of the auxiliary head's parameters (dropped from exported policies)."""


def without_aux_head(params):
    """`params` without the auxiliary head: what a policy needs to act."""
    inner = {k: v for k, v in params["params"].items() if k != AUX_HEAD}
    return {**params, "params": inner}


def forward_flops(config: NetworkConfig, image_size: int, frame_stack: int, num_actions: int) -> int:
    """Floating-point operations of one observation's forward pass (2 per multiply-add of the
    convolutions and dense layers; activations and biases are not counted)."""
    side, channels, flops = image_size, frame_stack, 0
    for features, kernel, stride in zip(config.conv_features, config.conv_kernels, config.conv_strides, strict=True):
        side = (side - kernel) // stride + 1
        flops += 2 * side * side * kernel * kernel * channels * features
        channels = features
    dense_inputs = side * side * channels + (channels if config.global_pool else 0)
    flops += 2 * dense_inputs * config.hidden + 2 * config.hidden * num_actions
    return flops
