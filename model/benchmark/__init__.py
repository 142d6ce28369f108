"""Frozen closed-loop benchmarks: named, versioned task suites and ``parksim benchmark``."""
