"""Closed-loop evaluation inside parksim: the runner, the tracking controller, the expert policy, E2E Parking's metrics, failure videos and ``parksim closed-loop``."""
