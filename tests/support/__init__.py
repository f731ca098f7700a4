"""Fixtures and helpers the test tiers share (``tests/unit``, ``tests/integration``, ``tests/system``).

The inputs and server harnesses that the benchmarks use as well live in :mod:`phasecat.testing`.
"""
