"""User-facing errors: one line that names the problem, turned into exit code 2 by the CLI."""

from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path


class UserError(Exception):
    """An error caused by the user's input (bad flag, missing or foreign file, infeasible task).

    The message must be a single line that names the problem; the command line prints it as
    ``parksim: error: <message>`` and exits with status 2.
    """


class LotError(UserError, ValueError):
    """A layout (``parksim.config.LotConfig``) outside the family: the message names the field."""


class InvalidSpawn(UserError):
    """A spawn pose starts in collision or outside the aisle (callers skip such tasks)."""


def _existing_ancestor(path):
    """The nearest existing ancestor of ``path`` (``path`` itself when it exists), absolute."""
    p = os.path.abspath(path)
    while not os.path.lexists(p):
        parent = os.path.dirname(p)
        if parent == p:
            break
        p = parent
    return p


def _probe_dir(folder: str, what: str, path) -> None:
    """Create and remove a temporary file in ``folder`` (a UserError when that fails)."""
    import tempfile  # not at the top: it pulls in ``random``, and every command imports this module

    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as e:
        raise UserError(f"{what} {str(path)!r}: cannot write in {folder} ({e.strerror or e})") from None


def check_out_file(path, what: str = "output file", formats: tuple[str, ...] | None = None,
                   make_parent: bool = False):
    """Check that a file can be written at ``path`` before any work is done; returns it as a ``Path``.

    ``formats`` (lower-case suffixes such as ``(".png", ".jpg")``) restricts the file name's ending.
    The parent folder must exist (or, with ``make_parent``, be creatable: no plain file on the way),
    ``path`` must not be a directory, and a file must be creatable in the folder (probed with a
    temporary file, which also catches read-only file systems and ``/proc``). Every failure is a
    one-line :class:`UserError` that names the path."""
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{what} {str(path)!r} is a directory; give a file name")
    if formats is not None and p.suffix.lower() not in formats:
        raise UserError(f"{what} {str(path)!r}: the file name must end in one of {', '.join(formats)}")
    parent = os.path.dirname(os.path.abspath(p))
    if not os.path.isdir(parent):
        anc = _existing_ancestor(parent)
        if os.path.lexists(anc) and not os.path.isdir(anc):
            raise UserError(f"{what} {str(path)!r}: {anc} is a file, not a folder")
        if not make_parent:
            raise UserError(f"{what} {str(path)!r}: folder {parent} does not exist")
        _probe_dir(anc, what, path)
        return p
    _probe_dir(parent, what, path)
    return p


def check_out_dir(path, what: str = "output folder"):
    """Check that ``path`` is, or can be created as, a writable folder (without creating it);
    returns it as a ``Path``. A plain file on the way or an unwritable place is a :class:`UserError`."""
    anc = _existing_ancestor(path)
    if not os.path.isdir(anc):
        if os.path.abspath(path) == anc:
            raise UserError(f"{what} {str(path)!r} exists and is a file, not a folder")
        raise UserError(f"{what} {str(path)!r}: {anc} is a file, not a folder")
    _probe_dir(anc, what, path)
    return Path(path)


@contextlib.contextmanager
def writing(path, what: str = "output file"):
    """A context manager turning an ``OSError`` raised while writing ``path`` (a full disk, a
    vanished folder) into one :class:`UserError` line that names the file and the cause; for a
    full disk also the file system's folder and its free space."""
    try:
        yield
    except OSError as e:
        raise UserError(os_error_line(e, path, what)) from None


def os_error_line(e: OSError, path, what: str = "output file") -> str:
    """One line for an ``OSError`` met while writing ``path`` (``e.filename`` when it names one)."""
    import errno
    import shutil

    where = e.filename if isinstance(e.filename, str) and e.filename else str(path)
    line = f"could not write {what} {str(path)!r}: {e.strerror or e}"
    if where != str(path):
        line += f" ({where})"
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        folder = _existing_ancestor(where)
        if not os.path.isdir(folder):
            folder = os.path.dirname(folder)
        try:
            free = shutil.disk_usage(folder).free / 2**20
            line += f"; the disk of {folder} has {free:.1f} MiB free: free some space and run the command again"
        except OSError:
            pass
    return line


def finite_float(text: str, name: str, *, positive: bool = False, minimum: float | None = None) -> float:
    """Parse ``text`` as a finite float (and > 0 with ``positive``, >= ``minimum`` when given);
    a :class:`UserError` naming ``name`` otherwise."""
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise UserError(f"{name} must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise UserError(f"{name} must be a finite number, got {text!r}")
    if positive and not v > 0:
        raise UserError(f"{name} must be positive, got {text!r}")
    if minimum is not None and v < minimum:
        raise UserError(f"{name} must be at least {minimum}, got {text!r}")
    return v
