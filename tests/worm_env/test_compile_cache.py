"""The commands' persistent compilation cache: where it lives, how it is turned off, and that a second
run loads the first one's compiles and gives the same numbers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from worm_env import compile_cache


def test_the_folder_follows_the_environment(tmp_path):
    assert compile_cache.cache_dir({compile_cache.ENV: str(tmp_path / "c")}) == tmp_path / "c"
    assert compile_cache.cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "worm-pipe" / "jax"
    for off in ("off", "0", "no", "False"):
        assert compile_cache.cache_dir({compile_cache.ENV: off}) is None


def test_turned_off_it_sets_nothing(monkeypatch):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv(compile_cache.ENV, "off")
    assert compile_cache.enable() is None
    assert "JAX_COMPILATION_CACHE_DIR" not in os.environ


def test_a_folder_that_cannot_be_made_leaves_it_off(monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    (tmp_path / "file").write_text("x")
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "file" / "cache"))
    assert compile_cache.enable() is None
    assert "JAX_COMPILATION_CACHE_DIR" not in os.environ


def _sim(cache: Path) -> tuple[dict, str]:
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update({compile_cache.ENV: str(cache), "JAX_LOG_COMPILES": "1",
                "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"})  # this small run's compiles are short
    proc = subprocess.run([sys.executable, "-m", "worm_env.sim_cli", "--machine", "seed", "--waveform", "sine",
                           "--freq", "500", "--cycles", "3", "--json"], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    out.pop("wall_s")
    return out, proc.stderr


def test_a_second_run_loads_the_compiles_and_gives_the_same_numbers(tmp_path):
    cache = tmp_path / "cache"
    first, log1 = _sim(cache)
    assert any(cache.iterdir()), "the first run cached nothing"
    assert "cache hit" not in log1
    second, log2 = _sim(cache)
    assert "Persistent compilation cache hit" in log2
    assert "PERSISTENT COMPILATION CACHE MISS" not in log2
    assert second == first
