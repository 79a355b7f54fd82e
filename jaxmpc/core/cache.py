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
import threading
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


# ------------------------------------------------------------------ traced programs
#
# The compile cache saves XLA's work, not JAX's: a second run still traces and lowers
# every program, and the robot's closed loop takes 4-5 s to trace (its scalar kernels
# are thousands of operations, batched again by vmap's scan rule). `exported` keeps the
# traced program too, as a `jax.export` artifact next to the compile cache, so that a
# second process deserialises it (milliseconds) instead of tracing. The key holds
# everything the program depends on: the source of every jaxmpc module, the jax and
# jaxlib versions, the caller's key (its static configuration and closed-over
# values), and the arguments' shapes, dtypes and shardings.

_SERIALIZED_TYPES: set = set()
TRITON_TARGETS = ("__gpu$xla.gpu.triton", "triton_kernel_call")
"""Custom-call targets of a Pallas GPU kernel (jax 0.11: the first), allowed in exports."""
_REGISTER = threading.Lock()  # sweeps export their programs from several threads


def source_digest() -> str:
    """sha256 over every .py file of the jaxmpc package: a code change invalidates
    every exported program."""
    import hashlib

    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _export_folder() -> Path | None:
    import jax

    if not jax.config.jax_enable_compilation_cache or not jax.config.jax_compilation_cache_dir:
        return None
    return Path(jax.config.jax_compilation_cache_dir) / "exports"


def _namedtuple_types(tree, found: set) -> set:
    """The NamedTuple classes in a nest of tuples, lists and dicts (optax states...)."""
    if isinstance(tree, tuple) and hasattr(type(tree), "_fields"):
        found.add(type(tree))
    if isinstance(tree, (tuple, list)):
        for x in tree:
            _namedtuple_types(x, found)
    elif isinstance(tree, dict):
        for x in tree.values():
            _namedtuple_types(x, found)
    return found


def _serializable(args=()) -> bool:
    """Registers with jax.export, once each, jaxmpc's output types and the NamedTuples
    in `args` (a program that returns an updated argument, the tuner's optimiser state,
    returns the same types); False without flatbuffers (jax.export's serialiser)."""
    import jax

    try:
        import flatbuffers  # noqa: F401
    except ImportError:
        return False
    from jaxmpc import rollout
    from jaxmpc.stability.linear import Linearisation

    with _REGISTER:
        for cls in _namedtuple_types(args, {rollout.Metrics, rollout.Traces, Linearisation}):
            if cls not in _SERIALIZED_TYPES:
                jax.export.register_namedtuple_serialization(
                    cls, serialized_name=f"{cls.__module__}.{cls.__qualname__}")
                _SERIALIZED_TYPES.add(cls)
    return True


def _arguments_key(args) -> str:
    import jax

    leaves, tree = jax.tree_util.tree_flatten(args)
    return repr((str(tree), [(x.shape, str(x.dtype), str(getattr(x, "sharding", None)))
                             for x in leaves]))


def exported(fn, args: tuple, key: str, folder: str | os.PathLike | None = None):
    """`fn` (jitted) as a jitted function of `args`, traced at most once per `key` over
    all processes that share the compile cache folder.

    Args:
      fn: a `jax.jit` function; args: example arguments (their avals and shardings
        are part of the key); key: what else the program depends on (for a sweep
        chunk: the LoopConfig and the closed-over base scenario); folder: where the
        programs are kept (default: `exports/` in the compile cache folder; none
        when the compile cache is off).
    Returns:
      a jitted function of `args` that calls the stored artifact (exported on the
      arguments' leaves, so their pytree types need no serialisation), or `fn`
      itself when the cache is off or jax.export cannot serialise here. Both compute the same program: the
      tests check replayed rows against stored ones bit for bit.
    """
    import hashlib

    import jax

    from jaxmpc.core import ckernel

    folder = Path(folder) if folder is not None else _export_folder()
    if folder is None or not _serializable(args):
        return fn
    ident = repr((source_digest(), jax.__version__, jax.lib.__version__,
                  jax.config.jax_enable_x64, [(str(d), d.device_kind) for d in jax.devices()],
                  key, _arguments_key(args)))
    path = folder / f"{hashlib.sha256(ident.encode()).hexdigest()}.jaxexport"
    # The program takes the arguments' leaves: their pytree types (Scenario, the plant
    # parameters) need no serialisation (the key holds the tree structure).
    leaves, tree = jax.tree_util.tree_flatten(args)
    try:
        serialized = path.read_bytes()
        program = jax.export.deserialize(bytearray(serialized))
        # The CPU kernels it calls (backend "cpu_kernel"), from their cached libraries.
        ckernel.load_targets(serialized)
    except Exception:  # noqa: BLE001 - missing, truncated or from another jax: trace anew
        # The fused plant kernel (backend "pallas") is a Triton custom call, compiled for
        # this card's architecture: the key names the card. The CPU kernels are custom
        # calls registered while the program traces (`ckernel.DisabledChecks`).
        flat = jax.jit(lambda *xs: fn(*jax.tree_util.tree_unflatten(tree, xs)))
        program = jax.export.export(flat, disabled_checks=ckernel.DisabledChecks(
            [jax.export.DisabledSafetyCheck.custom_call(t) for t in TRITON_TARGETS]))(*leaves)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_bytes(program.serialize())
            tmp.replace(path)  # atomic: a reader sees the whole file or none
        except OSError:
            pass  # read-only cache: the program still runs, untraced next time is lost
    return jax.jit(lambda *a: program.call(*jax.tree_util.tree_leaves(a)))
