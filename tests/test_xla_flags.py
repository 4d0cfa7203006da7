"""mjx-peg's default XLA flags, and the CPU hang they prevent."""

import os
import subprocess
import sys
import textwrap

import pytest

from mjx_peg.xla_flags import CPU_SCHEDULER_FLAG, apply_default_flags, with_default_flags


def test_the_scheduler_flag_is_added_to_what_the_user_set():
    assert with_default_flags("") == f"--{CPU_SCHEDULER_FLAG}=false"
    assert with_default_flags("--xla_force_host_platform_device_count=2") == (
        f"--xla_force_host_platform_device_count=2 --{CPU_SCHEDULER_FLAG}=false"
    )


@pytest.mark.parametrize("value", ["true", "false"])
def test_a_scheduler_choice_of_the_user_is_kept(value):
    environ = {"XLA_FLAGS": f"--{CPU_SCHEDULER_FLAG}={value}"}
    assert not apply_default_flags(environ)
    assert environ["XLA_FLAGS"] == f"--{CPU_SCHEDULER_FLAG}={value}"


def test_applying_twice_changes_nothing_the_second_time():
    environ = {}
    assert apply_default_flags(environ)
    first = environ["XLA_FLAGS"]
    assert not apply_default_flags(environ)
    assert environ["XLA_FLAGS"] == first


def _run_python(script: str, timeout: float, **env_updates) -> subprocess.CompletedProcess:
    env = {key: value for key, value in os.environ.items() if key != "XLA_FLAGS"}
    env.update(env_updates)
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(script)], capture_output=True, text=True, timeout=timeout, env=env
    )


def test_importing_mjx_peg_sets_the_flag_before_jax_starts():
    result = _run_python(
        """
        import os
        import mjx_peg
        from jax._src import xla_bridge
        print(xla_bridge.backends_are_initialized(), os.environ["XLA_FLAGS"])
        """,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["False", f"--{CPU_SCHEDULER_FLAG}=false"]


def test_a_late_import_warns_that_the_flag_is_not_in_effect():
    result = _run_python(
        """
        import warnings
        import jax
        jax.numpy.zeros(1).block_until_ready()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            import mjx_peg
        print([str(w.message) for w in caught if w.category is RuntimeWarning])
        """,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "is not in effect" in result.stdout


def test_a_large_batch_of_mjx_steps_finishes_on_the_cpu():
    # Without the flag, 256 to 1024 envs hung within two calls on the 2-core CPU.
    result = _run_python(
        """
        import jax, jax.numpy as jnp
        from mujoco import mjx
        from mjx_peg import make_env
        env = make_env()
        data = mjx.make_data(env.mjx_model, impl="jax")
        batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (1024,) + x.shape), data)
        step = jax.jit(jax.vmap(lambda d: mjx.step(env.mjx_model, d)))
        for _ in range(10):
            jax.block_until_ready(step(batch))
        print("finished")
        """,
        timeout=240,
        JAX_PLATFORMS="cpu",
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("finished")
