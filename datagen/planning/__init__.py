"""The expert's planner: Hybrid A* with Reeds-Shepp expansion, exact rectangle collision checks, heuristics, paths and the scenario file."""
