"""Open-loop evaluation: the paper's metrics, the evaluation over a split, the report tables and ``parksim evaluate``."""
