"""User-facing errors: one line that names the problem, turned into exit code 2 by the CLI."""

from __future__ import annotations


class UserError(Exception):
    """An error caused by the user's input (bad flag, missing or foreign file, infeasible task).

    The message must be a single line that names the problem; the command line prints it as
    ``parksim: error: <message>`` and exits with status 2.
    """


class InvalidSpawn(UserError):
    """A spawn pose starts in collision or outside the aisle (callers skip such tasks)."""
