"""From episodes to tensors: sample building (ground truth), the shared input builder, the torch dataset and synthetic episodes for tests."""
