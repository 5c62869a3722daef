"""Numerical floors shared by every layer (importable from anywhere, imports nothing)."""

TINY = 1e-300
"""The least magnitude a divisor (or a scale a quantity is divided by) is given, so that a value
that is exactly 0 (an objective, a load fraction, a plot's range) yields a finite quotient
instead of a division by zero; far below any physical value in the package's units."""
