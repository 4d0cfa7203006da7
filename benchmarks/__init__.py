"""The benchmarks behind `mjx-peg bench`: they import the library (mjx_peg, train, teleop), never the reverse.

    benchmarks.cli      the `mjx-peg bench` dispatcher
    benchmarks.env      `bench env`: env-steps/s of the batched env step, against mjx.ray
    benchmarks.train    `bench train`: wall-clock of a training run to a target success
    benchmarks.memory   `bench memory`: bytes per env and per transition; the largest run that fits
    benchmarks.gym_peer `bench gym`: Stable-Baselines3's DQN against ours on the Gymnasium env
    benchmarks.learner  `bench learner`: gradient steps/s per network variant
    benchmarks.runtime  `bench runtime`: the interactive runtime's real-time factor and latency

Each uses only the library's public API. Results and how they were run: docs/benchmarks.md.
"""
