"""Suite-wide JAX configuration: float64, strict dtype and rank promotion, two host devices."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
# scipy's BLAS threads fight JAX's for the two cores; one BLAS thread is faster here.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# Two host devices, so sweeps in the suite shard over both CI cores (set before JAX starts).
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")
