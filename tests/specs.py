"""Spec texts shared by several test modules (not a test module)."""

TINY_PENDULUM_SPEC = """
[sweep]
name = "tiny"
plant = "pendulum"
task = "velocity"
duration = 0.1
controllers = ["mpc"]
samples = 2
seed = 3
chunk_size = 2

[grid]
Hp = [2, 6]
"""
"""Four pendulum variants (two horizons x two samples) under velocity MPC, in chunks of 2."""
