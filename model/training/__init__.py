"""Training: losses, the training loop with its schedule, checkpoints and DDP, and ``parksim train``."""
