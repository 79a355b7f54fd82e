"""Shared maths with no I/O: pytree helpers, small linear algebra, integrators, quaternions."""
