"""Measuring the model: the held-out evaluation, metrics, and the synthetic scans of the benchmarks."""
