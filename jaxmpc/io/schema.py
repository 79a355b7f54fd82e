"""One schema mechanism for every input file: parameter files and every spec kind.

A schema is a tree of small field types (`Number`, `Choice`, `Flag`, `Text`, `Name`,
`ListOf`, `Table`). `validate(tree, schema, source)` checks a parsed TOML tree
against it and returns a plain dict with every default filled in. Every failure is a
`SpecError` (a `ValueError`) with one shape:

    <file>: <field>: got <value>; expected <what is allowed>

An unknown key names the allowed keys and the nearest one ("did you mean ..."). Nothing
here imports jax: validation always finishes before anything is traced or compiled.

Example:
    >>> schema = Table({"duration": Number(lo=0, hi=600, lo_open=True, unit="s")})
    >>> validate({"duration": 2.5}, schema, "tune.toml")
    {'duration': 2.5}
"""

from __future__ import annotations

import difflib
import json
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

REQUIRED: Any = object()
"""Marks a field without a default."""


class SpecError(ValueError):
    """A bad input value: `source` (file), `field` (dotted path), `got`, `expected`."""

    def __init__(self, source: str, field: str, got: str, expected: str):
        self.source, self.field, self.got, self.expected = source, field, got, expected
        super().__init__(f"{source}: {field}: got {got}; expected {expected}")


def fail(source: str, field: str, value: Any, expected: str) -> None:
    """Raises the one error shape for `value` at `field` of `source`."""
    raise SpecError(source, field, _show(value), expected)


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _key(key: Any) -> str:
    """A key as it appears in a field path (quoted when empty or unusual)."""
    key = str(key)
    return key if re.fullmatch(r"[\w.\-]+", key) else json.dumps(key)


def did_you_mean(key: str, allowed: Sequence[str]) -> str:
    """' (did you mean 'x'?)' for the nearest allowed key, or ''."""
    near = difflib.get_close_matches(str(key), [str(a) for a in allowed], n=1, cutoff=0.6)
    return f" (did you mean {near[0]!r}?)" if near else ""


def is_number(value: Any) -> bool:
    """A real number; not a bool or a string."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_))


class Field:
    """Base of the field types: `default` (REQUIRED = none) and `check`."""

    default: Any = REQUIRED

    def describe(self) -> str:
        raise NotImplementedError

    def check(self, value: Any, path: str, source: str) -> Any:
        raise NotImplementedError


@dataclass(frozen=True)
class Number(Field):
    """A finite real number (or an array of them, of `shape`) in a range.

    `lo`/`hi` bound the value (None: unbounded), `lo_open`/`hi_open` make a bound
    strict, `integer` asks for whole numbers. Returns a float (an int when integer,
    a float64 array when shape is not ()).
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    shape: tuple[int, ...] = ()
    unit: str = ""
    default: Any = REQUIRED

    def describe(self) -> str:
        kind = "an integer" if self.integer else "a finite number"
        if self.shape:
            kind = f"an array of shape {self.shape} of {'integers' if self.integer else 'finite numbers'}"
        if self.lo is None and self.hi is None:
            rng = ""
        else:
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            rng = f" in {'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"
        return kind + rng + (f" {self.unit}" if self.unit else "")

    def check(self, value, path, source):
        def numeric(v):
            if isinstance(v, (list, tuple)):
                return all(numeric(x) for x in v)
            return is_number(v)

        if not numeric(value) or (not self.shape and isinstance(value, (list, tuple))):
            fail(source, path, value, self.describe())
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            fail(source, path, value, self.describe())
        if arr.shape != self.shape or not np.all(np.isfinite(arr)):
            fail(source, path, value, self.describe())
        if self.integer and not np.all(arr == np.round(arr)):
            fail(source, path, value, self.describe())
        if self.lo is not None and np.any(arr <= self.lo if self.lo_open else arr < self.lo):
            fail(source, path, value, self.describe())
        if self.hi is not None and np.any(arr >= self.hi if self.hi_open else arr > self.hi):
            fail(source, path, value, self.describe())
        if self.shape:
            return arr
        return int(arr) if self.integer else float(arr)


@dataclass(frozen=True)
class Choice(Field):
    """One of a fixed set of strings."""

    options: tuple[str, ...]
    default: Any = REQUIRED

    def describe(self) -> str:
        return "one of " + ", ".join(repr(o) for o in self.options)

    def check(self, value, path, source):
        if not isinstance(value, str) or value not in self.options:
            hint = did_you_mean(value, self.options) if isinstance(value, str) else ""
            fail(source, path, value, self.describe() + hint)
        return value


@dataclass(frozen=True)
class Flag(Field):
    """true or false."""

    default: Any = REQUIRED

    def describe(self) -> str:
        return "true or false"

    def check(self, value, path, source):
        if not isinstance(value, bool):
            fail(source, path, value, self.describe())
        return value


@dataclass(frozen=True)
class Text(Field):
    """A string (optionally matching `pattern`, described by `what`)."""

    pattern: str | None = None
    what: str = "a string"
    default: Any = REQUIRED

    def describe(self) -> str:
        return self.what

    def check(self, value, path, source):
        if not isinstance(value, str) or (
                self.pattern is not None and re.fullmatch(self.pattern, value) is None):
            fail(source, path, value, self.describe())
        return value


NAME_PATTERN = r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}"


def Name(default: Any = REQUIRED) -> Text:  # noqa: N802 - a field constructor
    """A plain name, safe as one path component: letters, digits, '_', '-', '.'
    (no separators, not '.' or '..', at most 128 characters)."""
    return Text(NAME_PATTERN, "a plain name (letters, digits, '_', '-', '.'; no path separators)", default)


def is_plain_name(name: str) -> bool:
    """True for a name `Name()` accepts."""
    return isinstance(name, str) and name not in (".", "..") and re.fullmatch(
        NAME_PATTERN, name) is not None


@dataclass(frozen=True)
class ListOf(Field):
    """A list of `item`, with `min_len` <= length <= `max_len` (None: unbounded),
    optionally without repeats."""

    item: Field
    min_len: int = 1
    max_len: int | None = None
    unique: bool = False
    default: Any = REQUIRED

    def describe(self) -> str:
        n = f"at least {self.min_len}" if self.max_len is None else (
            f"{self.min_len}" if self.min_len == self.max_len else
            f"{self.min_len} to {self.max_len}")
        return f"a list of {n} values, each {self.item.describe()}" + (
            ", without repeats" if self.unique else "")

    def check(self, value, path, source):
        if not isinstance(value, list) or len(value) < self.min_len or (
                self.max_len is not None and len(value) > self.max_len):
            fail(source, path, value, self.describe())
        out = [self.item.check(v, f"{path}[{i}]", source) for i, v in enumerate(value)]
        if self.unique and len(set(map(repr, out))) != len(out):
            fail(source, path, value, self.describe())
        return out


@dataclass(frozen=True)
class Table(Field):
    """A TOML table with known `fields`; unknown keys are refused with a hint.

    `keys`/`values`: a table whose keys are data (e.g. sweep axes): every key must
    pass `keys(key) -> str | None` (an error message, or None when allowed) and every
    value is checked by `values` (a Field, or a callable key -> Field).
    `default`: {} fills an absent optional table from its fields' defaults.
    """

    fields: Mapping[str, Field] = field(default_factory=dict)
    keys: Callable[[str], str | None] | None = None
    values: Field | Callable[[str], Field] | None = None
    default: Any = REQUIRED

    def describe(self) -> str:
        if self.keys is not None:
            return "a table of named entries"
        return "a table with keys " + ", ".join(self.fields)

    def check(self, value, path, source):
        if not isinstance(value, dict):
            fail(source, path or "(top level)", value, self.describe())
        prefix = f"{path}." if path else ""
        out = {}
        for key, v in value.items():
            where = f"{prefix}{_key(key)}"
            if key in self.fields:
                continue
            if self.keys is not None:
                problem = self.keys(key)
                if problem is not None:
                    fail(source, where, key, problem)
                spec = self.values(key) if callable(self.values) and not isinstance(
                    self.values, Field) else self.values
                out[key] = spec.check(v, where, source)
            else:
                got = f"unknown key {key!r}"
                if isinstance(v, dict):  # name what the unknown table holds, too
                    got = f"unknown table {key!r} (holding {', '.join(flatten(v, where + '.'))})"
                raise SpecError(source, where, got,
                                f"one of {', '.join(self.fields)}{did_you_mean(key, list(self.fields))}")
        for key, spec in self.fields.items():
            where = f"{prefix}{key}"
            if key in value:
                out[key] = spec.check(value[key], where, source)
            elif spec.default is REQUIRED:
                raise SpecError(source, where, "nothing (the key is missing)", spec.describe())
            elif isinstance(spec, Table) and spec.default == {}:
                out[key] = spec.check({}, where, source)
            else:
                out[key] = spec.default
        return out


@dataclass(frozen=True)
class Either(Field):
    """The first of `options` that accepts the value (e.g. a list or a table)."""

    options: tuple[Field, ...]
    default: Any = REQUIRED

    def describe(self) -> str:
        return " or ".join(o.describe() for o in self.options)

    def check(self, value, path, source):
        for option in self.options:
            try:
                return option.check(value, path, source)
            except SpecError:
                continue
        fail(source, path, value, self.describe())


def validate(tree: Any, schema: Table, source: str) -> dict:
    """Checks a parsed TOML tree against `schema`; returns the values with defaults.

    Raises:
      SpecError: the first bad field, as "<source>: <field>: got ...; expected ...".
    """
    return schema.check(tree, "", source)


def nested(dotted: Mapping[str, Field]) -> Table:
    """A Table from fields named by dotted paths ("link.mass" -> [link] mass)."""
    root: dict = {}
    for key, spec in dotted.items():
        node = root
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = spec

    def build(node: dict) -> Table:
        fields = {k: build(v) if isinstance(v, dict) else v for k, v in node.items()}
        optional = all(f.default is not REQUIRED for f in fields.values())
        return Table(fields, default={} if optional else REQUIRED)

    return build(root)


def flatten(values: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"link": {"mass": 1}} -> {"link.mass": 1} (the inverse of `nested`'s layout)."""
    out = {}
    for k, v in values.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


__all__ = [
    "Choice", "Either", "Field", "Flag", "ListOf", "Name", "Number", "REQUIRED", "SpecError",
    "Table", "Text", "did_you_mean", "fail", "flatten", "is_number", "is_plain_name", "nested",
    "validate",
]
