"""Orchestration: the resumable generator, per-task jobs, the local process pool, the Ray backend, the expert grid and the dataset commands."""
