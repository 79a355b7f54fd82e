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
drift. Printed: elementwise arithmetic, comparisons and selects (`_BINARY`,
`_COMPARE`, `_UNARY`, ...), `dot_general` and reductions in index order, the
operations that only move elements (applied to the operand's element indices),
`cond`, and anything known while printing (folded); anything else raises, naming
the primitive. The compiler is told not to contract `a * b + c` into FMAs and not
to reassociate (no -ffast-math), so results agree with XLA's to round-off (tested
in float64).

Two ways in: `kernel` (an XLA FFI custom call on batches, `W` lanes) and `Native`
(one variant through ctypes, no JAX on the call path: the real-time step,
`jaxmpc.realtime.native_position_step`).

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

_BINARY = {"add": "+", "add_any": "+", "sub": "-", "mul": "*", "div": "/"}
_COMPARE = {"lt": "<", "le": "<=", "gt": ">", "ge": ">=", "eq": "==", "ne": "!="}
_LOGICAL = {"and": "&", "or": "|"}  # on lane masks
_UNARY = {"neg": "-({})", "sqrt": "vsqrt({})", "rsqrt": "(T(1) / vsqrt({}))",
          "abs": "vabs({})", "sin": "vsin({})", "cos": "vcos({})", "exp": "vexp({})",
          "log": "vlog({})"}
_REDUCE = {"reduce_sum": "{} + {}", "reduce_max": "({0} > {1}) ? {0} : {1}",
           "reduce_min": "({0} < {1}) ? {0} : {1}", "reduce_or": "{} | {}",
           "reduce_and": "{} & {}"}
_IDENTITY = ("copy", "copy_p", "stop_gradient")
# Operations that only move elements, with how many leading operands are data (None:
# all): printed by applying the primitive to the data's element indices (any other
# operand, such as gather's indices, must be known while printing).
_STRUCTURAL = {"squeeze": 1, "broadcast_in_dim": 1, "reshape": 1, "transpose": 1, "rev": 1,
               "gather": 1, "dynamic_slice": 1, "expand_dims": 1, "slice": 1, "unstack": 1,
               "split": 1, "pad": 2, "concatenate": None, "stack": None}
_INLINE = ("pjit", "closed_call", "custom_jvp_call", "custom_vjp_call", "jit")

_CTYPE = {np.dtype(np.float32): "float", np.dtype(np.float64): "double"}

_PRELUDE = r"""
#include <cmath>
#include <cstdint>
#include <cstring>

typedef {T} T;
typedef T V __attribute__((vector_size({W} * sizeof(T))));

static inline V vload(const T* p) {{ V v; std::memcpy(&v, p, sizeof(V)); return v; }}
static inline void vstore(T* p, V v) {{ std::memcpy(p, &v, sizeof(V)); }}
#define LANEWISE(name, f) \
  static inline V name(V a) {{ V r; for (int l = 0; l < {W}; ++l) r[l] = f(a[l]); return r; }}
LANEWISE(vsqrt, std::sqrt) LANEWISE(vabs, std::fabs) LANEWISE(vsin, std::sin)
LANEWISE(vcos, std::cos) LANEWISE(vexp, std::exp) LANEWISE(vlog, std::log)
static inline V vconst(T c) {{ return V{{}} + c; }}
static inline auto vmask(bool b) {{ return vconst(T(0)) < vconst(T(b ? 1 : 0)); }}
"""


class Unsupported(ValueError):
    """`fn` uses an operation this generator does not print."""


def _literal(x) -> str:
    v = float(np.asarray(x))
    if not np.isfinite(v):
        raise Unsupported(f"ckernel: non-finite constant {v!r}")
    return f"vconst(T({v.hex()}))"


def _align(name: str, *lists) -> list:
    """The element lists of an operation's operands at one length, a one-element list
    (a scalar) repeated against the others; any other mismatch is refused."""
    n = max(len(x) for x in lists)
    if any(len(x) not in (1, n) for x in lists):
        raise Unsupported(f"ckernel: {name} of operands with "
                          f"{' and '.join(str(len(x)) for x in lists)} elements")
    return [x * n if len(x) == 1 else x for x in lists]


def _platform_branch(platforms) -> int:
    """The branch `platform_index` picks on the CPU (an entry naming it, else the default)."""
    for i, names in enumerate(platforms):
        if names is not None and "cpu" in names:
            return i
    return next(i for i, names in enumerate(platforms) if names is None)


class _Printer:
    """Prints one jaxpr as C++ statements on vectors of W lanes.

    A value is one of: a list of the C names of its elements (row-major), a
    kernel input ("input", i, rows) not loaded yet, or a numpy array when it is
    known while printing (literals, closed-over constants, iota, and anything
    computed from those alone: folded here, by the primitive itself)."""

    def __init__(self):
        self.lines: list[str] = []
        self.count = 0

    def fresh(self, expr: str) -> str:
        name = f"v{self.count}"
        self.count += 1
        self.lines.append(f"  const auto {name} = {expr};")
        return name

    def names(self, x) -> list:
        """The C names of a value's elements, loading or writing out constants."""
        if isinstance(x, tuple):
            return [self.fresh(f"vload(in{x[1]} + {k} * lanes + j)") for k in range(x[2])]
        if isinstance(x, np.ndarray):
            if x.dtype == np.bool_:
                return [f"vmask({'true' if v else 'false'})" for v in x.ravel()]
            return [_literal(v) for v in x.ravel()]
        return x

    def eqn(self, eqn, ins: list) -> list:
        name = eqn.primitive.name
        p = eqn.params
        if name in _INLINE:  # a nested jaxpr (jit, custom derivative): printed in place
            inner = p.get("jaxpr") or p.get("call_jaxpr") or p.get("fun_jaxpr")
            return self.closed(inner, ins)
        if name == "platform_index":
            return [np.asarray(_platform_branch(p["platforms"]), np.int32)]
        if name == "cond":
            return self.cond(p["branches"], ins[0], ins[1:])
        if all(isinstance(x, np.ndarray) for x in ins):  # known now: fold
            with jax.ensure_compile_time_eval():  # eagerly, also inside an outer trace
                out = eqn.primitive.bind(*ins, **p)
            return [np.asarray(o) for o in (out if eqn.primitive.multiple_results else [out])]
        if name == "slice" and isinstance(ins[0], tuple):  # rows of a kernel input: loaded here
            i = ins[0][1]
            (picked,) = self.moved(eqn, 1, [])
            return [[self.fresh(f"vload(in{i} + {int(k)} * lanes + j)") for k in picked]]
        if name in _STRUCTURAL:
            k = _STRUCTURAL[name] or len(ins)
            data = [x for d in ins[:k] for x in self.names(d)]
            return [[data[int(i)] for i in out] for out in self.moved(eqn, k, ins[k:])]
        ins = [self.names(x) for x in ins]
        kinds = {np.dtype(v.aval.dtype).kind for v in eqn.invars}
        if kinds - {"f"} and name not in (*_COMPARE, *_LOGICAL, "not", "reduce_or", "reduce_and",
                                         "select_n", "convert_element_type"):
            # Computed integers exist only as lane masks (a bool as a branch index):
            # arithmetic on them would print mask arithmetic.
            raise Unsupported(f"ckernel: {name} on computed {sorted(kinds)} values")
        if name in _BINARY or name in _COMPARE or name in _LOGICAL or name in ("max", "min"):
            a, b = _align(name, *ins)
            op = {**_BINARY, **_COMPARE, **_LOGICAL}.get(name)
            if op is not None:  # comparisons give lane masks (0 or -1 per lane)
                return [[self.fresh(f"{x} {op} {y}") for x, y in zip(a, b)]]
            op = ">" if name == "max" else "<"  # (unlike XLA's, not NaN-propagating)
            return [[self.fresh(f"({x} {op} {y}) ? {x} : {y}") for x, y in zip(a, b)]]
        if name == "not":
            return [[self.fresh(f"~{x}") for x in ins[0]]]
        if name == "select_n":
            pred, *cases = ins
            if len(cases) != 2:
                raise Unsupported("ckernel: select_n with more than two cases")
            f, t = cases
            return [[self.fresh(f"({c}) ? {y} : {x}")
                     for c, x, y in zip(*_align(name, pred, f, t))]]
        if name in _UNARY:
            return [[self.fresh(_UNARY[name].format(x)) for x in ins[0]]]
        if name in _REDUCE:
            return [self.reduce(_REDUCE[name], eqn, ins[0])]
        if name == "dot_general":
            return [self.dot(eqn, *ins)]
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
            if src == np.bool_ and np.issubdtype(dst, np.floating):  # a lane mask to 0.0 / 1.0
                return [[self.fresh(f"({m}) ? vconst(T(1)) : vconst(T(0))") for m in ins[0]]]
            if src == np.bool_ and np.issubdtype(dst, np.integer):  # a mask as a branch index
                return [ins[0]]
            if src == dst:  # a weak type made strong: the kernel has one float type
                return [ins[0]]
            raise Unsupported(f"ckernel: a conversion from {src} to {dst}")
        if name in _IDENTITY:
            return [ins[0]]
        raise Unsupported(f"ckernel: the primitive {name!r} is not supported (write the "
                          "function with unrolled scalar arithmetic)")

    @staticmethod
    def moved(eqn, n_data: int, others: list) -> list:
        """Per output, which element of the data operands (numbered on, in operand
        order) each of its elements is, found by applying the primitive to the data's
        element indices; `others`, its remaining operands, must be known."""
        index, start = [], 0
        for v in eqn.invars[:n_data]:
            size = int(np.prod(v.aval.shape))
            index.append(np.arange(start, start + size, dtype=np.int32).reshape(v.aval.shape))
            start += size
        if any(not isinstance(a, np.ndarray) for a in others):
            raise Unsupported(f"ckernel: {eqn.primitive.name} with computed indices")
        params = dict(eqn.params)
        if "fill_value" in params:
            params["fill_value"] = -1  # a gather out of bounds: refused below
        with jax.ensure_compile_time_eval():
            out = eqn.primitive.bind(*index, *others, **params)
        out = [np.asarray(o).ravel() for o in (out if eqn.primitive.multiple_results else [out])]
        if any(np.any(o < 0) for o in out):
            raise Unsupported(f"ckernel: {eqn.primitive.name} reads outside its operand")
        return out

    def reduce(self, op: str, eqn, x: list) -> list:
        """A reduction over eqn's axes, in index order."""
        shape, axes = eqn.invars[0].aval.shape, tuple(eqn.params["axes"])
        keep = [d for d in range(len(shape)) if d not in axes]
        index = np.arange(len(x)).reshape(shape).transpose(keep + list(axes))
        out = []
        for row in index.reshape(int(np.prod([shape[d] for d in keep])), -1):
            acc = x[row[0]]
            for k in row[1:]:
                acc = self.fresh(op.format(acc, x[k]))
            out.append(acc)
        return out

    def dot(self, eqn, a: list, b: list) -> list:
        """dot_general: out[batch, lhs free, rhs free] = sum over the contracted axes."""
        (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
        ls, rs = eqn.invars[0].aval.shape, eqn.invars[1].aval.shape
        lf = [d for d in range(len(ls)) if d not in lc and d not in lb]
        rf = [d for d in range(len(rs)) if d not in rc and d not in rb]
        size = lambda s, dims: int(np.prod([s[d] for d in dims]))  # noqa: E731
        nb, nc = size(ls, lb), size(ls, lc)
        L = np.arange(len(a)).reshape(ls).transpose([*lb, *lf, *lc]).reshape(nb, -1, nc)
        R = np.arange(len(b)).reshape(rs).transpose([*rb, *rc, *rf]).reshape(nb, nc, -1)
        out = []
        for bi in range(nb):
            for i in range(L.shape[1]):
                for k in range(R.shape[2]):
                    acc = None
                    for c in range(nc):
                        t = self.fresh(f"{a[L[bi, i, c]]} * {b[R[bi, c, k]]}")
                        acc = t if acc is None else self.fresh(f"{acc} + {t}")
                    out.append(acc if acc is not None else _literal(0.0))
        return out

    def cond(self, branches, index, operands: list) -> list:
        """lax.cond / switch: a known index prints its branch; a lane mask (a bool
        converted to the index) prints both branches and selects per lane."""
        if isinstance(index, np.ndarray):
            k = int(np.clip(index, 0, len(branches) - 1))
            return self.closed(branches[k], operands)
        if len(branches) != 2 or len(index) != 1:
            raise Unsupported("ckernel: a computed cond index other than a bool")
        false, true = (self.closed(b, operands) for b in branches)
        return [[self.fresh(f"({index[0]}) ? {y} : {x}")
                 for x, y in zip(*_align("cond", self.names(f), self.names(t)))]
                for f, t in zip(false, true)]

    def closed(self, jx, args: list) -> list:
        """Prints a (closed) jaxpr on args (per invar, a value as above); returns its
        outputs' values."""
        consts = jx.consts if hasattr(jx, "consts") else ()
        jx = jx.jaxpr if hasattr(jx, "consts") else jx
        env = {v: np.asarray(c) for v, c in zip(jx.constvars, consts)}
        env.update(zip(jx.invars, args))

        def read(atom):
            return np.asarray(atom.val) if hasattr(atom, "val") else env[atom]  # a Literal

        for eqn in jx.eqns:
            outs = self.eqn(eqn, [read(a) for a in eqn.invars])
            for var, o in zip(eqn.outvars, outs):
                env[var] = o
        return [read(v) for v in jx.outvars]


def source(fn, in_rows: tuple, dtype, width: int = None) -> tuple[str, int]:
    """(C++ source, output rows) of the kernel of fn(*inputs) -> (out_rows, 1), each
    input an (in_rows[i], 1) array of dtype: one variant's scalars. `width`: variants
    per vector operation (default W; 1 for one robot, `native`)."""
    width = W if width is None else int(width)
    dtype = np.dtype(dtype)
    if dtype not in _CTYPE:
        raise ValueError(f"ckernel: dtype {dtype} (expected float32 or float64)")
    closed = jax.make_jaxpr(fn)(*[jax.ShapeDtypeStruct((r, 1), dtype) for r in in_rows])
    (out_aval,) = [v.aval for v in closed.jaxpr.outvars]
    if out_aval.ndim != 2 or out_aval.shape[1] != 1:
        raise ValueError(f"ckernel: fn must return an (out_rows, 1) array; got {out_aval.shape}")
    pr = _Printer()
    (out,) = pr.closed(closed, [("input", i, r) for i, r in enumerate(in_rows)])
    out = pr.names(out)
    out_rows = out_aval.shape[0]
    if len(out) != out_rows:
        raise Unsupported("ckernel: the output is not one value per row")
    body = "\n".join(pr.lines)
    stores = "\n".join(f"  vstore(out + {k} * lanes + j, {x});" for k, x in enumerate(out))
    buf = f"ffi::Buffer<ffi::DataType::{'F32' if dtype == np.float32 else 'F64'}>"
    args = ", ".join(f"{buf} in{i}_" for i in range(len(in_rows)))
    binds = "".join(f".Arg<{buf}>()" for _ in in_rows)
    ptrs = "\n".join(f"  const T* in{i} = in{i}_.typed_data();" for i in range(len(in_rows)))
    ins = ", ".join(f"const T* in{i}" for i in range(len(in_rows)))
    text = (_PRELUDE.format(T=_CTYPE[dtype], W=width)
            + f"\nstatic inline void one({ins}, T* out, int64_t lanes, int64_t j) {{\n"
            + body + "\n" + stores + "\n}\n\n"
            # A direct call (ctypes: `Native`; or C++ compiled with -DJAXMPC_NO_FFI, which
            # needs no XLA headers), lanes a multiple of width.
            + "extern \"C\" void jaxmpc_run(const T* const* ins, T* out, int64_t lanes) {\n"
            + f"  for (int64_t j = 0; j < lanes; j += {width}) one("
            + ", ".join(f"ins[{i}]" for i in range(len(in_rows))) + ", out, lanes, j);\n}\n\n"
            + "#ifndef JAXMPC_NO_FFI\n#include \"xla/ffi/api/ffi.h\"\nnamespace ffi = xla::ffi;\n\n"
            + f"static ffi::Error impl({args}, ffi::Result<{buf}> out_) {{\n"
            + ptrs + "\n  T* out = out_->typed_data();\n"
            + "  const auto dims = out_->dimensions();\n"
            + "  const int64_t lanes = dims.back();\n"
            + f"  if (lanes % {width} != 0) return ffi::Error::InvalidArgument(\"lanes % W\");\n"
            # Leading dimensions (an outer vmap, `vmap_method="broadcast_all"`): one
            # (rows, lanes) problem after another.
            + "  int64_t outer = 1;\n"
            + "  for (size_t d = 0; d + 2 < dims.size(); ++d) outer *= dims[d];\n"
            + "  for (int64_t b = 0; b < outer; ++b)\n"
            + f"    for (int64_t j = 0; j < lanes; j += {width}) one("
            + ", ".join(f"in{i} + b * {r} * lanes" for i, r in enumerate(in_rows))
            + f", out + b * {out_rows} * lanes, lanes, j);\n"
            + "  return ffi::Error::Success();\n}\n\n"
            + "XLA_FFI_DEFINE_HANDLER_SYMBOL(handler, impl, ffi::Ffi::Bind()" + binds
            + f".Ret<{buf}>());\n#endif  // JAXMPC_NO_FFI\n")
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


def library(text: str, ffi: bool = True) -> tuple[str, Path]:
    """(digest, path) of the compiled library of `text`: built with the system's C++
    compiler unless the cache holds it. Without `ffi`, no XLA header is needed and the
    library exports only `jaxmpc_run` (-DJAXMPC_NO_FFI)."""
    flags = FLAGS if ffi else (*FLAGS, "-DJAXMPC_NO_FFI")
    digest = hashlib.sha256((text + repr(flags) + _host()).encode()).hexdigest()[:20]
    folder = _folder()
    lib = folder / f"{digest}.so"
    if lib.exists():
        return digest, lib
    cxx = compiler()
    if cxx is None:
        raise RuntimeError("ckernel: no C++ compiler found (set CXX, or install g++)")
    folder.mkdir(parents=True, exist_ok=True)
    src = folder / f"{digest}.{os.getpid()}.cc"
    src.write_text(text)
    tmp = folder / f"{digest}.{os.getpid()}.so"
    include = ("-I", jax.ffi.include_dir()) if ffi else ()
    cmd = [cxx, *flags, *include, str(src), "-o", str(tmp)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"ckernel: {' '.join(cmd)} failed:\n{res.stderr[-4000:]}")
    tmp.replace(lib)  # atomic: another process sees the whole library or none
    src.unlink(missing_ok=True)
    return digest, lib


def build(text: str) -> str:
    """Compiles (or finds in the cache) the library of `text`, registers its handler
    with XLA's FFI on the CPU, and returns the target's name."""
    with _LOCK:
        digest, lib = library(text)
        if digest in _TARGETS:
            return _TARGETS[digest]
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


class Native:
    """A kernel called directly through ctypes, with no JAX dispatch: for one robot
    in a real-time loop (`jaxmpc.realtime.native_position_step`).

    `call(*inputs)` takes arrays of in_rows[i] values (anything numpy converts) and
    returns a new (out_rows,) numpy array of dtype. The inputs are copied into
    buffers the kernel reads, so the caller's arrays are never aliased. `source` is
    the C++ text: compiled with -DJAXMPC_NO_FFI it needs no XLA headers, and a C or
    C++ program calls `jaxmpc_run(inputs, out, 1)` (inputs: an array of pointers)."""

    def __init__(self, fn, in_rows: tuple, dtype):
        self.dtype = np.dtype(dtype)
        self.source, self.out_rows = source(fn, tuple(int(r) for r in in_rows), self.dtype,
                                            width=1)
        with _LOCK:
            _, lib = library(self.source, ffi=False)
        self._run = ctypes.CDLL(str(lib)).jaxmpc_run
        self._run.argtypes = (ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64)
        self._run.restype = None
        self._ins = [np.zeros(int(r), self.dtype) for r in in_rows]
        self._ptrs = (ctypes.c_void_p * len(in_rows))(*[b.ctypes.data for b in self._ins])
        self._ptrs_address = ctypes.addressof(self._ptrs)

    def __call__(self, *inputs) -> np.ndarray:
        if len(inputs) != len(self._ins):
            raise TypeError(f"ckernel.Native: {len(self._ins)} inputs, got {len(inputs)}")
        for i, (buf, x) in enumerate(zip(self._ins, inputs)):
            if np.shape(x) != buf.shape:
                raise ValueError(f"ckernel.Native: input {i} has shape {np.shape(x)}; "
                                 f"expected {buf.shape}")
            buf[...] = x
        out = np.empty(self.out_rows, self.dtype)
        self._run(self._ptrs_address, out.ctypes.data, 1)
        return out


__all__ = ["DisabledChecks", "FLAGS", "Native", "TARGET_PREFIX", "Unsupported", "W", "available",
           "build", "compiler", "kernel", "library", "load_targets", "source"]
