"""Benchmark statistics (simulator-free): Wilson intervals and episode summaries."""

from .stats import summarize, wilson_interval

__all__ = ["summarize", "wilson_interval"]
