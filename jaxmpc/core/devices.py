"""Splitting the CPU into several XLA devices, so that a sharded batch runs as several
streams at once.

Measured, not derived: with one XLA:CPU device the robot's jitted closed loop kept
1.6 of this project's 2 cores busy (process CPU time over wall time); XLA runs the
loop on one thread and its small per-step fusions cannot fill the pool. With the
variant axis sharded over several host devices (the sweep does this, `jaxmpc.sweep`),
several loops run at once: on those 2 cores the robot closed loop ran about 1.6-2x
faster with 4 devices than with 1 (`benchmarks/cpu_devices.py` prints the table).
Results agree to float32 round-off, not bit for bit: XLA vectorises a shorter
per-device batch differently.

Count, first match wins:
  1. `n` passed in;
  2. $JAXMPC_CPU_DEVICES (an integer >= 1; "off" or "1": one device);
  3. a count already set in XLA_FLAGS (--xla_force_host_platform_device_count) is kept;
  4. `DEFAULT_PER_CORE` x the cores this process may run on.
The command line applies it at start-up; a library user calls `split_cpu()` right
after `import jax`, or sets `jax_num_cpu_devices` directly.
"""

from __future__ import annotations

import os

DEFAULT_PER_CORE = 2
"""Devices per core: 4 on 2 cores was the fastest of 1, 2, 4, 8 (`benchmarks/cpu_devices.py`)."""
MAX_DEVICES = 256


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity)."""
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
        return min(MAX_DEVICES, DEFAULT_PER_CORE * usable_cores())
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


def _xla_flag_count() -> int | None:
    """The count of XLA_FLAGS' --xla_force_host_platform_device_count, if set."""
    for flag in os.environ.get("XLA_FLAGS", "").split():
        name, _, value = flag.lstrip("-").partition("=")
        if name == "xla_force_host_platform_device_count" and value.isdigit():
            return int(value)
    return None


def split_cpu(n: int | None = None) -> int:
    """Asks XLA for `n` CPU devices (None: `default_cpu_devices()`), if JAX has not
    started its backends yet; otherwise changes nothing.

    Returns:
      the number of CPU devices this process will have (or has).
    """
    import jax

    if n is None and not os.environ.get("JAXMPC_CPU_DEVICES", "").strip():
        forced = _xla_flag_count()
        if forced is not None:  # the user's own XLA_FLAGS setting stands
            return forced
    n = default_cpu_devices() if n is None else int(n)
    if not 1 <= n <= MAX_DEVICES:
        raise ValueError(f"split_cpu: n = {n}; expected an integer in [1, {MAX_DEVICES}]")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # backends already started: keep what this process has
        return len(jax.devices("cpu"))
    return n


__all__ = ["DEFAULT_PER_CORE", "MAX_DEVICES", "default_cpu_devices", "split_cpu", "usable_cores"]
