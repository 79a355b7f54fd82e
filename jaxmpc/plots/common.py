"""What the plot modules share: a figure without pyplot's global state, saving it,
and the grid value that means "no mismatch"."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def figure(**kwargs):
    """A matplotlib Figure (Agg canvas; nothing registered with pyplot)."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def save(fig, path: str | Path, dpi: int = 110) -> Path:
    """Lays out and writes `fig` as PNG (the folder is created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    return path


def nominal_value(values) -> float:
    """The grid value closest to 0 (no mismatch)."""
    values = np.unique(values)
    return float(values[np.argmin(np.abs(values))])


def at_nominal(df, axes, reference=None):
    """The rows of `df` whose every axis in `axes` is at its value nearest 0
    (that value read from `reference`, default the rows kept so far)."""
    for a in axes:
        df = df[df[a] == nominal_value((df if reference is None else reference)[a])]
    return df


def varying_axes(df, skip) -> list[str]:
    """The numeric (not boolean) columns of `df` outside `skip` that take more than
    one value: the axes a table varies over."""
    from pandas.api.types import is_bool_dtype, is_numeric_dtype

    return [c for c in df.columns if c not in skip and is_numeric_dtype(df[c])
            and not is_bool_dtype(df[c]) and df[c].nunique() > 1]


__all__ = ["at_nominal", "figure", "nominal_value", "save", "varying_axes"]
