"""Configuration of the trainer: frozen dataclasses with a docstring per field, and presets."""

from __future__ import annotations

import dataclasses

from mjx_peg.config import EnvConfig, RenderConfig, check_field_types
from mjx_peg.config import require as _require

NETWORK_DTYPES = ("float32", "bfloat16")
CONV_IMPLS = ("direct", "space_to_depth", "im2col")


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """The Q-network: a Nature-DQN-like convolutional torso and a linear head."""

    conv_features: tuple[int, ...] = (32, 64, 64)
    """Output channels of each convolution."""
    conv_kernels: tuple[int, ...] = (8, 4, 3)
    """Kernel size of each convolution."""
    conv_strides: tuple[int, ...] = (4, 2, 1)
    """Stride of each convolution."""
    hidden: int = 512
    """Width of the dense layer after the torso."""
    dtype: str = "float32"
    """Compute dtype of the layers: "float32" or "bfloat16" (mixed precision). Parameters,
    gradients and the returned action values stay float32."""
    conv_impl: str = "direct"
    """How a convolution is computed: "direct"; "space_to_depth" (the input's stride x stride
    blocks become channels and the convolution runs at stride 1; where the stride does not
    divide the kernel, "direct" is used); or "im2col" (the kernel's k x k strided slices of the
    input side by side, then one matrix product, which XLA's CPU backend runs faster than its
    convolutions). The same function and parameters in all three."""
    layer_norm: bool = False
    """LayerNorm after each convolution (over its whole feature map) and after the dense layer,
    before their ReLUs (as PQN's Q-networks)."""
    dueling: bool = False
    """A dueling head: Q = V + A - mean(A), from two linear heads on the dense layer."""
    global_pool: bool = False
    """Also feed the dense layer each of the last convolution's channels maxed over the image:
    what a feature detects (the jaws' roll) reaches the dense layer through the same weights
    wherever in the image it is, while the flattened map keeps where it is."""

    def __post_init__(self):
        check_field_types(self)
        n = len(self.conv_features)
        _require(n > 0, "conv_features", "needs at least one convolution")
        _require(len(self.conv_kernels) == n, "conv_kernels", f"needs {n} entries, one per convolution")
        _require(len(self.conv_strides) == n, "conv_strides", f"needs {n} entries, one per convolution")
        _require(all(f > 0 for f in self.conv_features), "conv_features", "must be positive")
        _require(all(k > 0 for k in self.conv_kernels), "conv_kernels", "must be positive")
        _require(all(s > 0 for s in self.conv_strides), "conv_strides", "must be positive")
        _require(self.hidden > 0, "hidden", "must be positive")
        _require(self.dtype in NETWORK_DTYPES, "dtype", f"{self.dtype!r}: choose one of {NETWORK_DTYPES}")
        _require(self.conv_impl in CONV_IMPLS, "conv_impl", f"{self.conv_impl!r}: choose one of {CONV_IMPLS}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Double DQN on batched MJX rollouts."""

    env: EnvConfig = EnvConfig()
    """The environment (the paper's MDP)."""
    network: NetworkConfig = NetworkConfig()
    """The Q-network."""
    seed: int = 0
    """Seed of everything random in the run."""
    num_envs: int = 32
    """Environments stepped in parallel (split over all local devices)."""
    rollout_steps: int = 16
    """Steps of every env per epoch, before the epoch's gradient steps."""
    total_env_steps: int = 200_000
    """Training stops after this many env steps (all envs together)."""
    replay_ratio: float = 0.25
    """Gradient steps per env step; an epoch makes round(replay_ratio * num_envs * rollout_steps)."""
    buffer_size: int = 100_000
    """Replay capacity in transitions (all envs together); frames are stored once."""
    learning_starts: int = 5_000
    """Env steps collected before the first gradient step."""
    batch_size: int = 128
    """Transitions per gradient step."""
    learning_rate: float = 3e-4
    """Adam's step size (at the first gradient step, with `learning_rate_end`)."""
    learning_rate_end: float | None = None
    """Adam's step size at the run's last gradient step, reached linearly from `learning_rate`
    over `total_gradient_steps` (None: constant). A step size that falls as a fixed budget ends
    keeps the last policies from jumping between good and bad ones."""
    max_grad_norm: float = 10.0
    """Gradients are clipped to this global norm."""
    gamma: float = 0.95
    """Discount factor (the paper's 0.95)."""
    n_step: int = 1
    """Rewards summed before the target bootstraps (n-step returns, as in Rainbow); cut at an
    episode's end, bootstrapping through truncations."""
    augment_pad: int = 0
    """DrQ's random shift: each sampled observation moved by up to this many pixels (0: off)."""
    aux_weight: float = 0.0
    """Weight of the auxiliary loss (`train.auxiliary`): a head on the Q-network's hidden layer
    learns to read the tool's and the ring's poses, d and the angle error from the frames, which
    shapes the torso faster than the TD error alone. The policy still acts on pixels (0: off)."""
    reward_transform: str = "progress"
    """How the learner's reward comes from the env's step (`train.losses.learning_rewards`):
    "progress": -(d + angle_weight * dtheta) as a potential, plus success_bonus at the goal;
    "paper": Eq. 1 as it is (use a reward_scale near 0.01); "signed_sqrt": sign(r) sqrt(|r|) of
    Eq. 1, its progress in mm or degrees. Eq. 1 pays for some closed loops of moves (see
    `learning_rewards`); "progress" pays for none. The env's reward and the logged returns stay Eq. 1."""
    reward_scale: float = 0.1
    """The learner's reward is multiplied by this."""
    angle_weight: float = 0.5
    """mm of d worth one degree of dtheta in the "progress" potential."""
    success_bonus: float = 10.0
    """Reward (mm, before scaling) of the step that reaches the goal, with "progress"."""
    mask_wall_switches: bool = True
    """With "paper" and "signed_sqrt": learn a reward of 0 where Eq. 1's angle term compares
    errors about two different walls (the closest wall changed within d_threshold): such
    rewards measure no progress, and a policy that hops between walls can farm them."""
    reward_clip: float | None = 100.0
    """With "paper" and "signed_sqrt": Eq. 1's rewards are clipped to [-reward_clip, reward_clip]
    before scaling (None: no clip). Eq. 1 jumps where the closest side changes (the angle error
    can jump by up to 90 degrees: a reward of up to 8100); 100 is the most a continuous step
    can earn, (10 mm)^2 or (10 deg)^2, so only those jumps are clipped."""
    target_update: str = "hard"
    """"hard": copy the online network every `target_period` gradient steps; "polyak"."""
    target_period: int = 500
    """Gradient steps between hard target copies."""
    polyak_tau: float = 0.005
    """Step of the Polyak average, with target_update="polyak"."""
    policy_average_tau: float | None = None
    """Step of an exponential moving average of the online weights, updated after every
    gradient step, that the greedy evaluations grade and a run exports (weight averaging, as
    in Nikishin et al. 2018 for DQN); None: the online weights themselves. The rollout always
    acts with the online weights, and the targets come from the target network."""
    huber_delta: float = 1.0
    """Delta of the Huber loss on the TD error."""
    epsilon_start: float = 1.0
    """Exploration rate at the start."""
    epsilon_end: float = 0.05
    """Exploration rate after the decay."""
    epsilon_decay_steps: int = 60_000
    """Env steps over which epsilon decays linearly."""
    eval_every: int = 20
    """Epochs between evaluations of the greedy policy (and checkpoints)."""
    eval_envs: int = 64
    """Fresh episodes per evaluation."""
    checkpoint_every: int = 20
    """Epochs between checkpoints (full state: networks, optimizer, replay, envs)."""
    keep_checkpoints: int = 2
    """Full checkpoints kept on disk."""
    stop_at_success: float = 1.1
    """Stop once an evaluation's greedy success rate reaches this (above 1: never): at its epoch,
    or after the next, if that one was already sent to the devices."""

    def __post_init__(self):
        check_field_types(self)
        for name in ("num_envs", "rollout_steps", "total_env_steps", "buffer_size", "batch_size", "target_period"):
            _require(getattr(self, name) > 0, name, "must be positive")
        for name in ("eval_every", "eval_envs", "checkpoint_every", "keep_checkpoints", "epsilon_decay_steps"):
            _require(getattr(self, name) > 0, name, "must be positive")
        _require(self.learning_starts >= 0, "learning_starts", "must be non-negative")
        _require(self.replay_ratio > 0, "replay_ratio", "must be positive")
        _require(self.learning_rate > 0, "learning_rate", "must be positive")
        _require(
            self.learning_rate_end is None or 0 <= self.learning_rate_end <= self.learning_rate,
            "learning_rate_end",
            "must be None or in [0, learning_rate]",
        )
        _require(self.max_grad_norm > 0, "max_grad_norm", "must be positive")
        _require(0.0 <= self.gamma < 1.0, "gamma", "must be in [0, 1)")
        _require(self.n_step >= 1, "n_step", "must be at least 1")
        _require(self.augment_pad >= 0, "augment_pad", "must be non-negative")
        _require(self.aux_weight >= 0, "aux_weight", "must be non-negative")
        _require(self.reward_scale > 0, "reward_scale", "must be positive")
        _require(self.reward_clip is None or self.reward_clip > 0, "reward_clip", "must be positive or None")
        _require(
            self.reward_transform in ("progress", "paper", "signed_sqrt"),
            "reward_transform",
            "must be 'progress', 'paper' or 'signed_sqrt'",
        )
        _require(self.angle_weight >= 0, "angle_weight", "must be non-negative")
        _require(self.success_bonus >= 0, "success_bonus", "must be non-negative")
        _require(self.target_update in ("hard", "polyak"), "target_update", "must be 'hard' or 'polyak'")
        _require(0.0 < self.polyak_tau <= 1.0, "polyak_tau", "must be in (0, 1]")
        _require(
            self.policy_average_tau is None or 0.0 < self.policy_average_tau <= 1.0,
            "policy_average_tau",
            "must be None or in (0, 1]",
        )
        _require(self.huber_delta > 0, "huber_delta", "must be positive")
        _require(0.0 <= self.epsilon_end <= self.epsilon_start <= 1.0, "epsilon_start", "need 0 <= end <= start <= 1")
        window = self.env.render.frame_stack + self.n_step
        _require(
            self.buffer_size // self.num_envs >= window + 1,
            "buffer_size",
            f"must hold at least {window + 1} steps of each of the {self.num_envs} envs",
        )
        _require(self.learning_starts <= self.total_env_steps, "learning_starts", "exceeds total_env_steps")

    @property
    def steps_per_epoch(self) -> int:
        """Env steps per epoch, all envs together."""
        return self.num_envs * self.rollout_steps

    @property
    def updates_per_epoch(self) -> int:
        """Gradient steps per epoch."""
        return max(1, round(self.replay_ratio * self.steps_per_epoch))

    @property
    def num_epochs(self) -> int:
        """Epochs in the run."""
        return -(-self.total_env_steps // self.steps_per_epoch)

    @property
    def total_gradient_steps(self) -> int:
        """Gradient steps in the run: `updates_per_epoch` in every epoch e (from 1) that
        `learns_after` its e * steps_per_epoch env steps, as `Trainer` learns."""
        epoch = 1
        while epoch <= self.num_epochs and not self.learns_after(epoch * self.steps_per_epoch):
            epoch += 1
        return self.updates_per_epoch * (self.num_epochs - epoch + 1)

    def learns_after(self, env_steps: int) -> bool:
        """Whether the epoch that ends with `env_steps` collected (all envs together) takes its
        gradient steps: `learning_starts` reached, and `batch_size` whole windows of
        frame_stack + n_step frames in the replay. Each env step writes one time slot of every
        env's ring (buffer_size // num_envs slots), so the count alone tells both."""
        window = self.env.render.frame_stack + self.n_step
        slots = min(env_steps // self.num_envs, self.buffer_size // self.num_envs)
        transitions = max(slots - window + 1, 0) * self.num_envs
        return env_steps >= self.learning_starts and transitions >= self.batch_size


SMALL_NETWORK = NetworkConfig(
    conv_features=(16, 32), conv_kernels=(8, 4), conv_strides=(4, 2), hidden=256, dueling=True
)
"""The `cpu` and `gpu-sample-rich` presets' Q-network (DQN 2013's torso) with a dueling head."""

_CPU_LEARNER = dict(
    learning_rate=1e-3,
    learning_rate_end=0.0,
    target_update="polyak",
    polyak_tau=0.005,
    n_step=3,
    aux_weight=1.0,
    augment_pad=4,
    success_bonus=100.0,
)
"""The `cpu` preset's learner (the ablation's winners), which `gpu-sample-rich` shares."""

# One GPU, sample-rich: the cpu preset's learner (its small network with a dueling head,
# 3-step returns, the auxiliary loss, DrQ's shift of 4, a success bonus of 100, Adam's step
# size falling from 1e-3 to 0, a Polyak-averaged target) on 4096 envs x 4 steps of the
# kinematic instrument, 32 gradient steps of 1024 an epoch of 16,384 env steps (on a GPU env
# steps are cheap and gradient steps the cost), mixed precision, space-to-depth convolutions.
# The sweep's runs of it learned (docs/benchmarks.md, "GPU preset sweep"); it is not the `gpu`
# preset until it has run alone as one.
_GPU_SAMPLE_RICH = TrainConfig(
    env=EnvConfig(instrument="kinematic"),
    network=dataclasses.replace(SMALL_NETWORK, dtype="bfloat16", conv_impl="space_to_depth"),
    num_envs=4096,
    rollout_steps=4,
    total_env_steps=6_553_600,
    replay_ratio=1 / 512,
    buffer_size=250_000,
    learning_starts=20_000,
    batch_size=1024,
    **_CPU_LEARNER,
    epsilon_decay_steps=1_000_000,
    eval_every=10,  # 163,840 env steps
    eval_envs=1024,
    checkpoint_every=100,  # a full checkpoint copies the 1 GB replay
)

PRESETS: dict[str, TrainConfig] = {
    # The README's main command, sized for a 2-core CPU: 64x64 frames on the kinematic
    # instrument, a network whose convolutions run as matrix products ("im2col") with a dueling
    # head, 3-step returns, the auxiliary loss, DrQ's shift of 4 pixels and a success bonus of 100;
    # 96 envs feed 64 gradient steps an epoch (the 2-core CPU's cost is the gradient steps; env
    # steps are cheap), with Adam's step size falling from 1e-3 to 0 over the run and a
    # Polyak-averaged target network (tau 0.005), which keeps the greedy policy steadier once it
    # is good than a hard copy every 250 gradient steps (docs/benchmarks.md, "Stability").
    "cpu": TrainConfig(
        env=EnvConfig(render=RenderConfig(image_size=64, supersample=2), instrument="kinematic"),
        network=dataclasses.replace(SMALL_NETWORK, conv_impl="im2col"),
        num_envs=96,
        rollout_steps=8,
        total_env_steps=192_000,
        replay_ratio=1 / 12,
        buffer_size=150_000,
        learning_starts=2_048,
        batch_size=64,
        **_CPU_LEARNER,
        epsilon_decay_steps=30_000,
        eval_every=50,
        eval_envs=256,
        checkpoint_every=50,
    ),
    # One GPU at scale: the cpu preset's learner (dueling head, 3-step returns, the auxiliary
    # loss, DrQ's shift of 4, a success bonus of 100, Adam at 1e-3) with a hard target copy every
    # 250 gradient steps, on 4096 envs x 4 steps of the kinematic instrument, 512 gradient steps
    # of 1024 per epoch, with mixed precision and space-to-depth convolutions.
    "gpu": TrainConfig(
        env=EnvConfig(instrument="kinematic"),
        network=NetworkConfig(dtype="bfloat16", conv_impl="space_to_depth", dueling=True),
        num_envs=4096,
        rollout_steps=4,
        total_env_steps=655_360,
        replay_ratio=1 / 32,
        buffer_size=250_000,
        learning_starts=20_000,
        batch_size=1024,
        learning_rate=1e-3,
        target_period=250,
        n_step=3,
        aux_weight=1.0,
        augment_pad=4,
        success_bonus=100.0,
        epsilon_decay_steps=100_000,
        eval_every=4,  # 65,536 env steps
        eval_envs=1024,
        checkpoint_every=20,  # a full checkpoint copies the 1 GB replay
    ),
    "gpu-sample-rich": _GPU_SAMPLE_RICH,
    # One GPU, long rollouts and few gradient steps: the sample-rich preset's learner on 4096 envs
    # x 32 steps an epoch with 16 gradient steps of 1024 (replay ratio 1/8192), a replay of
    # 1,048,576 transitions, epsilon falling over 16M env steps, the frames drawn by the Pallas
    # kernel. Its training loop runs at about half the env alone's rate, and it reaches 95% as
    # soon as `gpu-sample-rich` from a cold start (docs/benchmarks.md, "Lower replay ratios").
    "gpu-fast": dataclasses.replace(
        _GPU_SAMPLE_RICH,
        env=EnvConfig(render=RenderConfig(kernel="pallas"), instrument="kinematic"),
        rollout_steps=32,
        total_env_steps=104_857_600,
        replay_ratio=1 / 8192,
        buffer_size=1_048_576,
        epsilon_decay_steps=16_000_000,
        eval_every=10,  # 1,310,720 env steps
        checkpoint_every=400,  # a full checkpoint copies the 4.4 GB replay
    ),
    # A few seconds: for tests and smoke runs.
    "tiny": TrainConfig(
        num_envs=4,
        rollout_steps=4,
        total_env_steps=64,
        replay_ratio=0.125,
        buffer_size=256,
        learning_starts=16,
        batch_size=8,
        network=NetworkConfig(conv_features=(8, 8), conv_kernels=(8, 4), conv_strides=(4, 2), hidden=32),
        epsilon_decay_steps=32,
        eval_every=2,
        eval_envs=4,
        checkpoint_every=2,
    ),
}
