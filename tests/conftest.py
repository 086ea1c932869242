import os
import shutil
import tempfile

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ["HELIXJAX_COMPILE_CACHE"] = "0"  # no state from earlier runs (the run's own cache: end of file)

# Compile for the tests, not for speed: most of the suite's time is XLA:CPU compiling small-batch
# programs that then run for milliseconds.  The classic fusion emitters and LLVM at -O0 compile
# a closed-loop rollout ~2.3x faster (8.7 -> 3.7 s).  No fast-math at any level; what changes
# is instruction selection (e.g. contraction of multiply-adds), i.e. round-off: one comparison
# next to a singular point moves by 2.4e-6 relative (test_chained_form, its oracle's round-off).
# HELIXJAX_TEST_XLA_DEFAULT=1 runs the suite with the compile settings users get.
_TEST_XLA_FLAGS = ("--xla_cpu_use_fusion_emitters=false", "--xla_backend_optimization_level=0")
if os.environ.get("HELIXJAX_TEST_XLA_DEFAULT", "0").strip().lower() in ("0", "", "false", "no", "off"):
    _flags = os.environ.get("XLA_FLAGS", "").split()
    _set = {f.split("=")[0] for f in _flags}
    os.environ["XLA_FLAGS"] = " ".join(_flags + [f for f in _TEST_XLA_FLAGS if f.split("=")[0] not in _set])

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

# One compilation cache per test run, empty at its start (no state from earlier runs) and
# shared by the xdist workers (the controller makes it before they start; they inherit the
# variable): a program that several tests build alike compiles once — ~100 of the suite's
# ~690 s of XLA compilation on 2 cores (12:19 -> 11:10 wall, one session).
_RUN_CACHE_ENV = "HELIXJAX_TEST_RUN_XLA_CACHE"
_owns_cache = False
if not os.environ.get(_RUN_CACHE_ENV):
    os.environ[_RUN_CACHE_ENV] = tempfile.mkdtemp(prefix="helixjax-test-xla-")
    _owns_cache = True
jax.config.update("jax_compilation_cache_dir", os.environ[_RUN_CACHE_ENV])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_unconfigure(config):
    if _owns_cache:
        shutil.rmtree(os.environ[_RUN_CACHE_ENV], ignore_errors=True)
