"""Benchmark matrices: sequences x sensors x pipelines/parameters, run as one task per cell."""
