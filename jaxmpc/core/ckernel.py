"""Batched CPU kernels in C++, generated from a JAX function of one variant's scalars.

Why: under `vmap`, XLA:CPU runs a small fixed-size computation (the cable robot's
plant step: about 5,000 scalar operations) as thousands of small fusions, each
loading and storing its operands for the whole batch; re-fusion repeats shared
work 2.5-3.4x (docs/issue13.md). A MuJoCo-style loop keeps one variant's working
set in registers. This module writes that loop: it traces `fn` to a jaxpr whose
values are all scalars, prints the jaxpr as straight-line C++ on GCC vector types
(`W` variants per operation, one lane each: SIMD across variants), compiles it
with the system's C++ compiler, and calls it through XLA's FFI as a custom call.

So the arithmetic is `fn`'s own, in the same order: no second implementation to
drift. Only the operations listed in `_BINARY` / `_UNARY` (and the structural
ones below) are supported; anything else raises, naming the primitive. The
compiler is told not to contract `a * b + c` into FMAs and not to reassociate
(no -ffast-math), so results agree with XLA's to round-off (tested in float64).

Layout: batch-last. Each input is a (rows, lanes) array, lanes a multiple of
`W`; the output is (out_rows, lanes). Built libraries are cached by the hash of
their source in the user's cache folder (`jaxmpc.core.cache.default_cache_dir`,
else a temporary folder).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import re
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

W = 8
"""Variants per vector operation (AVX2: 8 float32 in one register, float64 in two)."""

TARGET_PREFIX = "jaxmpc_ckernel_"
"""Every FFI target this module registers is named TARGET_PREFIX + its source hash."""

_BINARY = {"add": "+", "sub": "-", "mul": "*", "div": "/"}
_COMPARE = {"lt": "<", "le": "<=", "gt": ">", "ge": ">=", "eq": "==", "ne": "!="}
_UNARY = {"neg": "-({})", "sqrt": "vsqrt({})", "rsqrt": "(T(1) / vsqrt({}))",
          "abs": "vabs({})"}
_IDENTITY = ("squeeze", "broadcast_in_dim", "reshape", "copy", "copy_p", "stop_gradient")
_INLINE = ("pjit", "closed_call", "custom_jvp_call", "custom_vjp_call", "jit")

_CTYPE = {np.dtype(np.float32): "float", np.dtype(np.float64): "double"}

_PRELUDE = r"""
#include <cmath>
#include <cstdint>
#include <cstring>
#include "xla/ffi/api/ffi.h"

typedef {T} T;
typedef T V __attribute__((vector_size({W} * sizeof(T))));

static inline V vload(const T* p) {{ V v; std::memcpy(&v, p, sizeof(V)); return v; }}
static inline void vstore(T* p, V v) {{ std::memcpy(p, &v, sizeof(V)); }}
static inline V vsqrt(V a) {{ V r; for (int l = 0; l < {W}; ++l) r[l] = std::sqrt(a[l]); return r; }}
static inline V vabs(V a) {{ V r; for (int l = 0; l < {W}; ++l) r[l] = std::fabs(a[l]); return r; }}
static inline V vconst(T c) {{ return V{{}} + c; }}
"""


class Unsupported(ValueError):
    """`fn` uses an operation this generator does not print."""


def _constant(x) -> list:
    """C expressions of a constant's elements, row-major."""
    return [_literal(v) for v in np.asarray(x).ravel()]


def _literal(x) -> str:
    v = float(np.asarray(x))
    if not np.isfinite(v):
        raise Unsupported(f"ckernel: non-finite constant {v!r}")
    return f"vconst(T({v.hex()}))"


def _paired(name: str, a: list, b: list) -> tuple[list, list]:
    """The elements of a binary operation's operands, a scalar repeated against an array."""
    if len(a) == len(b):
        return a, b
    if len(a) == 1:
        return a * len(b), b
    if len(b) == 1:
        return a, b * len(a)
    raise Unsupported(f"ckernel: {name} of operands with {len(a)} and {len(b)} elements")


class _Printer:
    """Prints one jaxpr as C++ statements on vectors of W lanes."""

    def __init__(self):
        self.lines: list[str] = []
        self.count = 0

    def fresh(self, expr: str) -> str:
        name = f"v{self.count}"
        self.count += 1
        self.lines.append(f"  const auto {name} = {expr};")
        return name

    def eqn(self, eqn, ins: list) -> list:
        name = eqn.primitive.name
        p = eqn.params
        if name in _INLINE:  # a nested jaxpr (jit, custom derivative): printed in place
            inner = p.get("jaxpr") or p.get("call_jaxpr") or p.get("fun_jaxpr")
            jx, consts = (inner.jaxpr, inner.consts) if hasattr(inner, "consts") else (inner, ())
            return self.closed(jx, dict(zip(jx.constvars, map(_constant, consts))), ins)
        if name == "slice":
            shape = eqn.invars[0].aval.shape
            index = tuple(slice(a, b, c) for a, b, c in zip(
                p["start_indices"], p["limit_indices"], p["strides"] or (1,) * len(shape)))
            picked = np.arange(int(np.prod(shape))).reshape(shape)[index].ravel()
            if isinstance(ins[0], tuple):  # rows of a kernel input (rows, 1): loaded here
                i = ins[0][1]
                return [[self.fresh(f"vload(in{i} + {int(k)} * lanes + j)") for k in picked]]
            return [[ins[0][int(k)] for k in picked]]
        # Any other use of a whole kernel input loads all its rows.
        ins = [[self.fresh(f"vload(in{x[1]} + {k} * lanes + j)") for k in range(x[2])]
               if isinstance(x, tuple) else x for x in ins]
        if name in _BINARY or name in _COMPARE or name in ("max", "min"):
            a, b = _paired(name, *ins)
            if name in _BINARY:
                return [[self.fresh(f"{x} {_BINARY[name]} {y}") for x, y in zip(a, b)]]
            if name in _COMPARE:  # a lane mask (0 or -1 per lane)
                return [[self.fresh(f"{x} {_COMPARE[name]} {y}") for x, y in zip(a, b)]]
            op = ">" if name == "max" else "<"  # (unlike XLA's, not NaN-propagating)
            return [[self.fresh(f"({x} {op} {y}) ? {x} : {y}") for x, y in zip(a, b)]]
        if name == "select_n":
            pred, *cases = ins
            if len(cases) != 2:
                raise Unsupported("ckernel: select_n with more than two cases")
            f, t = cases
            return [[self.fresh(f"({c}) ? {y} : {x}") for c, x, y in zip(pred, f, t)]]
        if name in _UNARY:
            return [[self.fresh(_UNARY[name].format(x)) for x in ins[0]]]
        if name == "integer_pow":
            y = int(p["y"])
            if not 1 <= y <= 4:
                raise Unsupported(f"ckernel: integer_pow with exponent {y}")
            out = []
            for x in ins[0]:
                r = x
                for _ in range(y - 1):
                    r = self.fresh(f"{r} * {x}")
                out.append(r)
            return [out]
        if name == "convert_element_type":
            src, dst = eqn.invars[0].aval.dtype, np.dtype(p["new_dtype"])
            if not np.issubdtype(dst, np.floating):
                raise Unsupported(f"ckernel: a conversion to {dst}")
            if src == np.bool_:  # a lane mask to 0.0 / 1.0
                return [[self.fresh(f"({m}) ? vconst(T(1)) : vconst(T(0))") for m in ins[0]]]
            return [ins[0]]
        if name in _IDENTITY:
            size = int(np.prod(eqn.outvars[0].aval.shape))
            if len(ins[0]) == size:
                return [ins[0]]
            if len(ins[0]) == 1:  # a scalar broadcast
                return [ins[0] * size]
            raise Unsupported(f"ckernel: {name} that repeats more than one value")
        if name in ("concatenate", "stack"):
            if p.get("dimension", p.get("axis", 0)) != 0 and any(len(x) > 1 for x in ins):
                raise Unsupported(f"ckernel: {name} along an inner axis")
            return [[x for part in ins for x in part]]  # row-major: the parts in order
        raise Unsupported(f"ckernel: the primitive {name!r} is not supported (write the "
                          "function with unrolled scalar arithmetic)")

    def closed(self, jx, consts: dict, args: list) -> list:
        """Prints jaxpr jx on args (per invar: a kernel input ("input", i, rows) or
        the C names of its elements, row-major); returns its outputs' names."""
        env = dict(consts)
        for var, a in zip(jx.invars, args):
            env[var] = a

        def read(atom):
            return _constant(atom.val) if hasattr(atom, "val") else env[atom]  # a Literal

        for eqn in jx.eqns:
            outs = self.eqn(eqn, [read(a) for a in eqn.invars])
            for var, o in zip(eqn.outvars, outs):
                env[var] = o
        return [read(v) for v in jx.outvars]


def source(fn, in_rows: tuple, dtype) -> tuple[str, int]:
    """(C++ source, output rows) of the kernel of fn(*inputs) -> (out_rows, 1), each
    input an (in_rows[i], 1) array of dtype: one variant's scalars."""
    dtype = np.dtype(dtype)
    if dtype not in _CTYPE:
        raise ValueError(f"ckernel: dtype {dtype} (expected float32 or float64)")
    closed = jax.make_jaxpr(fn)(*[jax.ShapeDtypeStruct((r, 1), dtype) for r in in_rows])
    (out_aval,) = [v.aval for v in closed.jaxpr.outvars]
    if out_aval.ndim != 2 or out_aval.shape[1] != 1:
        raise ValueError(f"ckernel: fn must return an (out_rows, 1) array; got {out_aval.shape}")
    pr = _Printer()
    consts = dict(zip(closed.jaxpr.constvars, map(_constant, closed.consts)))
    (out,) = pr.closed(closed.jaxpr, consts, [("input", i, r) for i, r in enumerate(in_rows)])
    out_rows = out_aval.shape[0]
    if len(out) != out_rows:
        raise Unsupported("ckernel: the output is not one value per row")
    body = "\n".join(pr.lines)
    stores = "\n".join(f"  vstore(out + {k} * lanes + j, {x});" for k, x in enumerate(out))
    buf = f"ffi::Buffer<ffi::DataType::{'F32' if dtype == np.float32 else 'F64'}>"
    args = ", ".join(f"{buf} in{i}_" for i in range(len(in_rows)))
    binds = "".join(f".Arg<{buf}>()" for _ in in_rows)
    ptrs = "\n".join(f"  const T* in{i} = in{i}_.typed_data();" for i in range(len(in_rows)))
    text = (_PRELUDE.format(T=_CTYPE[dtype], W=W)
            + "\nnamespace ffi = xla::ffi;\n\n"
            + "static inline void one(const T* " + ", const T* ".join(
                f"in{i}" for i in range(len(in_rows)))
            + ", T* out, int64_t lanes, int64_t j) {\n" + body + "\n" + stores + "\n}\n\n"
            + f"static ffi::Error impl({args}, ffi::Result<{buf}> out_) {{\n"
            + ptrs + "\n  T* out = out_->typed_data();\n"
            + "  const auto dims = out_->dimensions();\n"
            + "  const int64_t lanes = dims.back();\n"
            + f"  if (lanes % {W} != 0) return ffi::Error::InvalidArgument(\"lanes % W\");\n"
            # Leading dimensions (an outer vmap, `vmap_method="broadcast_all"`): one
            # (rows, lanes) problem after another.
            + "  int64_t outer = 1;\n"
            + "  for (size_t d = 0; d + 2 < dims.size(); ++d) outer *= dims[d];\n"
            + "  for (int64_t b = 0; b < outer; ++b)\n"
            + f"    for (int64_t j = 0; j < lanes; j += {W}) one("
            + ", ".join(f"in{i} + b * {r} * lanes" for i, r in enumerate(in_rows))
            + f", out + b * {out_rows} * lanes, lanes, j);\n"
            + "  return ffi::Error::Success();\n}\n\n"
            + "XLA_FFI_DEFINE_HANDLER_SYMBOL(handler, impl, ffi::Ffi::Bind()" + binds
            + f".Ret<{buf}>());\n")
    return text, out_rows


def compiler() -> str | None:
    """The C++ compiler ($CXX, else c++ / g++ on the PATH), or None."""
    for c in (os.environ.get("CXX"), "c++", "g++"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


def available() -> bool:
    """Whether kernels can be built here: a C++ compiler and XLA's FFI headers."""
    return compiler() is not None and (Path(jax.ffi.include_dir()) / "xla" / "ffi").exists()


def _folder() -> Path:
    from jaxmpc.core.cache import default_cache_dir

    base = default_cache_dir()
    return (Path(base) if base is not None else Path(tempfile.gettempdir()) / "jaxmpc") / "ckernels"


FLAGS = ("-O2", "-std=c++17", "-shared", "-fPIC", "-march=native", "-ffp-contract=off",
         "-fno-math-errno")
"""Compiler flags: no FMA contraction and no reassociation, so the arithmetic is fn's."""


@functools.lru_cache(maxsize=1)
def _host() -> str:
    """This CPU's architecture and instruction-set flags: with -march=native a library
    is only valid where it was built, so a cache shared between machines keys on them."""
    flags = ""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith(("flags", "Features"))), "")
    except OSError:
        pass
    return platform.machine() + " " + " ".join(sorted(flags.split()))


_LOCK = threading.Lock()
_TARGETS: dict[str, str] = {}  # source hash -> registered FFI target name


def build(text: str) -> str:
    """Compiles (or finds in the cache) the library of `text`, registers its handler
    with XLA's FFI on the CPU, and returns the target's name."""
    digest = hashlib.sha256((text + repr(FLAGS) + _host()).encode()).hexdigest()[:20]
    with _LOCK:
        if digest in _TARGETS:
            return _TARGETS[digest]
        cxx = compiler()
        if cxx is None:
            raise RuntimeError("ckernel: no C++ compiler found (set CXX, or install g++)")
        folder = _folder()
        folder.mkdir(parents=True, exist_ok=True)
        lib = folder / f"{digest}.so"
        if not lib.exists():
            src = folder / f"{digest}.{os.getpid()}.cc"
            src.write_text(text)
            tmp = folder / f"{digest}.{os.getpid()}.so"
            cmd = [cxx, *FLAGS, "-I", jax.ffi.include_dir(), str(src), "-o", str(tmp)]
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0:
                raise RuntimeError(f"ckernel: {' '.join(cmd)} failed:\n{res.stderr[-4000:]}")
            tmp.replace(lib)  # atomic: another process sees the whole library or none
            src.unlink(missing_ok=True)
        return _register(digest, lib)


def _register(digest: str, lib: Path) -> str:
    """Loads a built library and registers its handler (the caller holds _LOCK)."""
    handle = ctypes.cdll.LoadLibrary(str(lib))
    name = TARGET_PREFIX + digest
    jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(handle.handler), platform="cpu")
    _TARGETS[digest] = name
    return name


def load_targets(serialized: bytes) -> None:
    """Registers every kernel a serialized program (`jax.export`'s bytes) calls, from
    the cached libraries; raises FileNotFoundError when one is not cached. The bytes
    name each target verbatim, so no module is rebuilt to find them."""
    found = re.findall(re.escape(TARGET_PREFIX.encode()) + rb"([0-9a-f]{20})", serialized)
    for digest in sorted({d.decode() for d in found}):
        with _LOCK:
            if digest in _TARGETS:
                continue
            lib = _folder() / f"{digest}.so"
            if not lib.exists():
                raise FileNotFoundError(f"ckernel: {lib} (the program must be traced anew)")
            _register(digest, lib)


class DisabledChecks(Sequence):
    """`jax.export`'s disabled safety checks: the given ones, and the custom call of
    every kernel registered so far. Read after the program is traced and lowered (when
    export checks its custom calls), so it includes the kernels that tracing built."""

    def __init__(self, given):
        self.given = list(given)

    def _all(self) -> list:
        with _LOCK:
            names = list(_TARGETS.values())
        return self.given + [jax.export.DisabledSafetyCheck.custom_call(t) for t in names]

    def __getitem__(self, i):
        return self._all()[i]

    def __len__(self):
        return len(self._all())


def kernel(fn, in_rows: tuple, dtype):
    """The batched kernel of fn: call(*inputs) with inputs (in_rows[i], lanes) of
    dtype, lanes a multiple of W, returns (out_rows, lanes). Runs on the CPU only."""
    text, out_rows = source(fn, tuple(int(r) for r in in_rows), dtype)
    name = build(text)

    def call(*inputs):
        lanes = inputs[0].shape[1]
        return jax.ffi.ffi_call(name, jax.ShapeDtypeStruct((out_rows, lanes), dtype),
                                vmap_method="broadcast_all")(*inputs)

    return call


__all__ = ["DisabledChecks", "FLAGS", "TARGET_PREFIX", "Unsupported", "W", "available", "build",
           "compiler", "kernel", "load_targets", "source"]
