import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ["HELIXJAX_COMPILE_CACHE"] = "0"  # tests compile from scratch (no state from earlier runs)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
