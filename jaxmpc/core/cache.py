"""JAX's persistent compilation cache, on by default for the command line.

A robot rollout compiles for seconds to tens of seconds on a CPU; with the
cache, a second process that compiles the same program loads it from disk.
Cache folder, first match wins:
  1. `cache_dir` passed in;
  2. $JAXMPC_CACHE_DIR (the value "off", "0" or "" disables the cache);
  3. $XDG_CACHE_HOME/jaxmpc, else ~/.cache/jaxmpc/jax.
The CLI's global `--no-cache` flag calls `enable_compile_cache(enabled=False)`.

Entries are keyed by JAX on the program, the jax/jaxlib versions, the
backend and the compile options, so a stale entry is never used; the folder
can be deleted at any time.
"""

from __future__ import annotations

import os
from pathlib import Path

_OFF = ("off", "0", "false", "no", "")


def default_cache_dir() -> Path | None:
    """The cache folder from the environment, or None when it is switched off."""
    env = os.environ.get("JAXMPC_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in _OFF else Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg).expanduser() / "jaxmpc"
    return Path.home() / ".cache" / "jaxmpc" / "jax"


def enable_compile_cache(cache_dir: str | os.PathLike | None = None,
                         enabled: bool = True) -> Path | None:
    """Turns JAX's persistent compilation cache on (or off) for this process.

    Every compile is cached, however short or small (the thresholds are set
    to zero), so the many sub-second CPU compiles of a sweep are cached too.
    Call it before the first compile; later calls change the folder for later
    compiles.

    Args:
      cache_dir: folder; None = `default_cache_dir()`.
      enabled: False switches the cache off.
    Returns:
      the folder in use, or None when the cache is off.
    """
    import jax

    folder = None
    if enabled:
        folder = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    if folder is None:
        jax.config.update("jax_enable_compilation_cache", False)
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # read-only home etc.: run without a cache rather than fail
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder
