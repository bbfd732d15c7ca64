"""Cycles, cross-validation, statistics, figures, benchmarks and experiments."""
