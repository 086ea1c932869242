import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ["HELIXJAX_COMPILE_CACHE"] = "0"  # tests compile from scratch (no state from earlier runs)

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
