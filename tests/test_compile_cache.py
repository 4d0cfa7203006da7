"""The persistent compile cache of the `mjx-peg` commands: which folder, and that it fills."""

import os
import pathlib
import subprocess
import sys
import textwrap

import pytest

from mjx_peg import cli, compile_cache

REPO = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("value", "default_on", "expected"),
    [
        (None, True, compile_cache.DEFAULT_DIR.expanduser()),
        (None, False, None),
        ("off", True, None),
        ("OFF", False, None),
        ("", True, None),
        ("/somewhere/cache", False, pathlib.Path("/somewhere/cache")),
    ],
)
def test_the_folder_comes_from_the_environment(monkeypatch, value, default_on, expected):
    if value is None:
        monkeypatch.delenv(compile_cache.ENV_VAR, raising=False)
    else:
        monkeypatch.setenv(compile_cache.ENV_VAR, value)
    assert compile_cache.cache_dir_from_environment(default_on) == expected


def test_an_unusable_folder_is_named_and_the_command_exits_2(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(ValueError, match="a-file"):
        compile_cache.enable_compile_cache(blocker / "cache")
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv(compile_cache.ENV_VAR, str(blocker / "cache"))
    assert cli.main(["eval", "checkpoints/ddqn-cpu", "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "MJX_PEG_COMPILE_CACHE" in err and "a-file" in err


COMPILE_TWICE = textwrap.dedent(
    """
    import sys, jax, jax.numpy as jnp
    from mjx_peg.compile_cache import enable_compile_cache
    enable_compile_cache(sys.argv[1])  # by default also a program that compiles in milliseconds
    f = jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T)
    print(float(f(jnp.ones((64, 64))).sum()))
    """
)


def test_a_compilation_lands_in_the_folder_and_the_next_process_reads_it(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["JAX_PLATFORMS"] = "cpu"
    cache = tmp_path / "cache"
    first = subprocess.run([sys.executable, "-c", COMPILE_TWICE, str(cache)], cwd=REPO, env=env, capture_output=True)
    assert first.returncode == 0, first.stderr.decode()[-2000:]
    entries = sorted(p.name for p in cache.iterdir())
    assert any(name.startswith("jit__lambda") for name in entries), entries
    stamps = {p.name: p.stat().st_mtime_ns for p in cache.iterdir()}
    second = subprocess.run([sys.executable, "-c", COMPILE_TWICE, str(cache)], cwd=REPO, env=env, capture_output=True)
    assert second.returncode == 0 and second.stdout == first.stdout
    assert {p.name: p.stat().st_mtime_ns for p in cache.iterdir()} == stamps  # read, not written again
