"""The README's two fresh-machine commands and .ci/run stay in step."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _readme_commands():
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```bash\n(.*?)```", text, re.S).group(1)
    return [line.strip() for line in block.strip().splitlines()]


def test_ci_runs_exactly_the_readme_test_command():
    setup, tests = _readme_commands()[:2]
    ci = [line.strip() for line in (ROOT / ".ci/run").read_text().splitlines()]
    assert tests in ci
    install = setup.split(" && .venv/bin/helixjax")[0]
    assert install in ci


def test_no_top_level_identify_or_control_module():
    text = (ROOT / "pyproject.toml").read_text()
    assert '"helixjax.identify" = "identify"' in text and '"helixjax.control" = "control"' in text
    pkgs = re.search(r"packages = \[(.*?)\]", text).group(1)
    assert all(p.strip().strip('"').startswith("helixjax") for p in pkgs.split(","))


def test_core_imports_nothing_from_upper_layers():
    for f in (ROOT / "helixjax").glob("*.py"):
        src = f.read_text()
        for layer in ("control", "identify", "experiments"):
            assert not re.search(rf"^\s*(from|import)\s+(helixjax\.)?{layer}\b", src, re.M), (f.name, layer)
            assert not re.search(rf"^\s*from\s+\.+{layer}\b", src, re.M), (f.name, layer)


def test_persistent_compile_cache_switch(tmp_path):
    """HELIXJAX_COMPILE_CACHE=0 turns the cache off; otherwise compiled programs land in HELIXJAX_CACHE_DIR."""
    import os
    import subprocess
    import sys

    code = ("import jax, jax.numpy as jnp\n"
            "from helixjax.compile_options import enable_persistent_cache as e\n"
            "d = e(min_compile_time_s=0.0)\n"
            "jax.jit(lambda x: jnp.sin(x) * 2.0)(jnp.arange(3.0)).block_until_ready()\n"
            "print(d)\n")
    env = {**os.environ, "HELIXJAX_CACHE_DIR": str(tmp_path / "xla"), "HELIXJAX_COMPILE_CACHE": "1"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == str(tmp_path / "xla")
    assert any((tmp_path / "xla").iterdir())
    env["HELIXJAX_COMPILE_CACHE"] = "0"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "None"
