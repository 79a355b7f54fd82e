"""The benchmark scripts still name what the package provides.

Benchmarks stay out of the suite (they time things), so a rename inside `jaxmpc` can break
one silently: `benchmarks/sweep_throughput.py` called `jaxmpc.tuning.cast` for a week after
`cast` moved to `jaxmpc.core.pytree`, and failed only when run. This test reads every script
without running it: each `from jaxmpc... import name` must resolve, and each `alias.attr`
where `alias` is an imported jaxmpc module must exist. Nothing is compiled or timed.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

BENCHMARKS = sorted((Path(__file__).parents[1] / "benchmarks").glob("*.py"))


def _jaxmpc_modules(tree: ast.AST) -> tuple[dict, list[str]]:
    """({alias: module} for the jaxmpc modules a script imports, [names that do not resolve])."""
    modules, missing = {}, []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("jaxmpc"):
            base = importlib.import_module(node.module)
            for alias in node.names:
                name = alias.asname or alias.name
                try:
                    modules[name] = importlib.import_module(f"{node.module}.{alias.name}")
                except ModuleNotFoundError:
                    if not hasattr(base, alias.name):
                        missing.append(f"{node.module}.{alias.name}")
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("jaxmpc"):
                    modules[alias.asname or alias.name] = importlib.import_module(alias.name)
    return modules, missing


@pytest.mark.parametrize("script", BENCHMARKS, ids=lambda p: p.name)
def test_benchmark_names_only_what_the_package_has(script):
    tree = ast.parse(script.read_text())
    modules, missing = _jaxmpc_modules(tree)
    missing += [f"{node.value.id}.{node.attr} (line {node.lineno})" for node in ast.walk(tree)
                if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in modules and not hasattr(modules[node.value.id], node.attr)]
    assert not missing, f"{script.name} names what jaxmpc no longer has: {missing}"
