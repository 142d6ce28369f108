"""A failed write while recording (a full disk, a file-size limit): the episode writer raises one
``OSError`` at the first failure, silences the SDK's per-message error log, and leaves no partial
file; ``parksim`` turns that into one line naming the disk; a rerun with space recovers."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import pytest

from parksim.errors import UserError, os_error_line, writing

ROOT = Path(__file__).resolve().parents[1]

_WRITE = textwrap.dedent("""
    import sys
    from model.data.synthetic import write_synthetic_mcap
    try:
        write_synthetic_mcap(sys.argv[1], 0)
    except OSError as e:
        print(f"OSError {e.errno} {e.filename}")
        sys.exit(3)
    print("written")
""")


def _write_episode(path: Path, preexec=None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-c", _WRITE, str(path)], capture_output=True, text=True, env=env,
                          preexec_fn=preexec, timeout=300)


def _limit_file_size() -> None:
    import resource
    import signal

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (60_000, 60_000))


def test_a_failed_write_is_one_oserror_and_no_partial_file(tmp_path):
    r = _write_episode(tmp_path / "ep.mcap", preexec=_limit_file_size)
    assert r.returncode == 3, (r.stdout, r.stderr[-2000:])
    assert r.stdout.split()[:2] == ["OSError", str(errno.EFBIG)]
    assert r.stdout.strip().endswith("ep.mcap.tmp")
    assert "error logging message" not in r.stderr and "McapError" not in r.stderr, r.stderr[-2000:]
    assert "panicked" not in r.stderr
    assert list(tmp_path.iterdir()) == []
    r = _write_episode(tmp_path / "ep.mcap")  # without the limit: a good file
    assert r.returncode == 0 and r.stdout.strip() == "written", r.stderr[-2000:]
    assert [p.name for p in tmp_path.iterdir()] == ["ep.mcap"]


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 100 KiB tmpfs (needs root and a kernel that allows the mount; skipped otherwise)."""
    mnt = tmp_path / f"tmpfs_{uuid.uuid4().hex[:6]}"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=100k", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_a_full_disk_then_a_rerun_with_space(small_tmpfs):
    r = _write_episode(small_tmpfs / "ep.mcap")
    assert r.returncode == 3, (r.stdout, r.stderr[-2000:])
    assert r.stdout.split()[:2] == ["OSError", str(errno.ENOSPC)]
    assert len(r.stderr.splitlines()) < 5, r.stderr[-2000:]
    assert list(small_tmpfs.iterdir()) == []
    line = os_error_line(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(small_tmpfs / "ep.mcap.tmp")),
                         small_tmpfs, "the generation in")
    assert f"the disk of {small_tmpfs} has" in line and "run the command again" in line
    subprocess.run(["mount", "-o", "remount,size=4m", str(small_tmpfs)], check=True)
    r = _write_episode(small_tmpfs / "ep.mcap")
    assert r.returncode == 0, r.stderr[-2000:]
    assert [p.name for p in small_tmpfs.iterdir()] == ["ep.mcap"]


def test_writing_turns_oserror_into_one_line(tmp_path):
    with pytest.raises(UserError) as ei:
        with writing(tmp_path / "out.png", "--out"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "out.png"))
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith(f"could not write --out '{tmp_path / 'out.png'}': No space left")
    assert f"the disk of {tmp_path} has" in msg
    with pytest.raises(UserError, match="Permission denied"):
        with writing("x", "--out"):
            raise PermissionError(errno.EACCES, "Permission denied", "x")
