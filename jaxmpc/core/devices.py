"""Splitting the CPU into several XLA devices, so that a sharded batch runs as several
streams at once.

On XLA:CPU one device runs a jitted loop on one thread and spreads every fusion of
its body over the core pool, waiting at each one's end. The robot's control period
is hundreds of small fusions, so most of those waits are idle cores. With the
variant axis sharded over several host devices (the sweep does this, `jaxmpc.sweep`),
several loops run at once and fill the waits: on the project's 2-core CPU the robot
closed loop runs about 1.6-2x faster with 4 devices than with 1
(`benchmarks/cpu_devices.py` prints the table). Results agree to float32 round-off,
not bit for bit: XLA vectorises a shorter per-device batch differently.

Count, first match wins:
  1. `n` passed in;
  2. $JAXMPC_CPU_DEVICES (an integer >= 1; "off" or "1": one device);
  3. `DEFAULT_PER_CORE` x the cores this process may run on.
The command line applies it at start-up; a library user calls `split_cpu()` right
after `import jax`, or sets `jax_num_cpu_devices` directly.
"""

from __future__ import annotations

import os

DEFAULT_PER_CORE = 2
"""Devices per core: 4 on 2 cores was the fastest of 1, 2, 4, 8 (`benchmarks/cpu_devices.py`)."""
MAX_DEVICES = 256


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def default_cpu_devices() -> int:
    """The device count from the environment, else `DEFAULT_PER_CORE` x the usable cores.

    Raises:
      ValueError: $JAXMPC_CPU_DEVICES is neither "off" nor an integer in [1, MAX_DEVICES].
    """
    env = os.environ.get("JAXMPC_CPU_DEVICES")
    if env is None or not env.strip():
        return min(MAX_DEVICES, DEFAULT_PER_CORE * _cores())
    if env.strip().lower() == "off":
        return 1
    try:
        n = int(env)
    except ValueError:
        n = 0
    if not 1 <= n <= MAX_DEVICES:
        raise ValueError(f"JAXMPC_CPU_DEVICES: got {env!r}; expected 'off' or an integer "
                         f"in [1, {MAX_DEVICES}]")
    return n


def split_cpu(n: int | None = None) -> int:
    """Asks XLA for `n` CPU devices (None: `default_cpu_devices()`), if JAX has not
    started its backends yet; otherwise changes nothing.

    Returns:
      the number of CPU devices this process will have (or has).
    """
    import jax

    n = default_cpu_devices() if n is None else int(n)
    if not 1 <= n <= MAX_DEVICES:
        raise ValueError(f"split_cpu: n = {n}; expected an integer in [1, {MAX_DEVICES}]")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # backends already started: keep what this process has
        return len(jax.devices("cpu"))
    return n


__all__ = ["DEFAULT_PER_CORE", "MAX_DEVICES", "default_cpu_devices", "split_cpu"]
