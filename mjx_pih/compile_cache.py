"""JAX's persistent compilation cache for the project's programs.

A second run on the same machine (a resume, the next command of a device call, the test
suite) loads every compile of the same env step, trainer and evaluation instead of redoing
it: a smoke run of ``mjx-pih-train`` took 149 s cold and 68 s warm on a 2-core CPU
(docs/decisions.md, "Persistent compilation cache").
"""

from __future__ import annotations

import os

ENV_VAR = "MJX_PIH_JAX_CACHE"
"""The cache directory; "off" (or empty) leaves the cache off."""
DEFAULT_DIR = os.path.join(os.path.expanduser("~"), ".cache", "mjx_pih_jax")


def enable() -> str | None:
    """Point JAX's persistent cache at ``$MJX_PIH_JAX_CACHE`` (default ``DEFAULT_DIR``) for
    every compile of a second or more; returns the directory, or None when turned off."""
    path = os.environ.get(ENV_VAR, DEFAULT_DIR)
    if path.strip().lower() in ("", "off", "0", "none"):
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
