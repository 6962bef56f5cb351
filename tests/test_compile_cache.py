"""The command line's JAX compilation cache (door_rl/training/compile_cache.py): where it goes,
and that a user's own JAX cache setting or DOOR_RL_JAX_CACHE=0 leaves JAX alone."""

import jax
import pytest

from door_rl.training import compile_cache


@pytest.fixture
def jax_cache_dir():
    saved = (jax.config.jax_compilation_cache_dir, jax.config.jax_compilation_cache_max_size)
    jax.config.update("jax_compilation_cache_dir", None)
    yield
    jax.config.update("jax_compilation_cache_dir", saved[0])
    jax.config.update("jax_compilation_cache_max_size", saved[1])


def test_the_cache_goes_under_the_user_cache_folder(monkeypatch, tmp_path, jax_cache_dir):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv("DOOR_RL_JAX_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compile_cache.enable() == tmp_path / "door_rl" / "jax"
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "door_rl" / "jax")
    assert jax.config.jax_compilation_cache_max_size == compile_cache.MAX_BYTES


@pytest.mark.parametrize("setting", [("JAX_COMPILATION_CACHE_DIR", ""), ("DOOR_RL_JAX_CACHE", "0")])
def test_a_users_setting_is_left_alone(monkeypatch, tmp_path, jax_cache_dir, setting):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setenv(*setting)
    assert compile_cache.enable() is None
    assert jax.config.jax_compilation_cache_dir is None
