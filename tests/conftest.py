"""Fixtures shared by the test files.

* ``run_parksim(*args, ok=True, timeout=600)``: the ``parksim`` command line in a fresh process, as a
  user runs it (``subprocess.CompletedProcess``; ``ok`` asserts exit status 0 and shows the output
  when not);
* ``run_command(register, argv)``: one sub-command's ``register`` on a bare ``parksim`` parser, parsed
  and run in this process; returns the handler's exit code (UserError propagates);
* ``needs_renderer``: skips the test where there is no headless OpenGL (fails instead on CI, where
  there must be one);
* ``tiny_checkpoint``: a ``tiny`` SunnyParking trained 2 steps on 2 synthetic episodes (session-wide),
  the planner behind the closed-loop tests;
* ``one_torch_thread``: torch limited to one thread for the test (small models on a shared machine
  run faster than on oversubscribed cores); use it with ``pytest.mark.usefixtures``.

Long end-to-end tests carry ``@pytest.mark.slow`` (``pytest -m "not slow"`` skips them; CI runs all).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

import pytest

# the closed loop's caches (the expert's comparison runs) of a test session live in a fresh folder of their own,
# inherited by the commands the tests run: no test reads a run kept by another session
os.environ["PARKSIM_CACHE_DIR"] = tempfile.mkdtemp(prefix="parksim-test-cache-")

PARKSIM = [sys.executable, "-c", "import sys; from parksim.cli import main; sys.exit(main())"]


@pytest.fixture(scope="session")
def run_parksim():
    def run(*args: str, ok: bool = True, timeout: float = 600) -> subprocess.CompletedProcess:
        r = subprocess.run([*PARKSIM, *map(str, args)], capture_output=True, text=True, timeout=timeout)
        if ok:
            assert r.returncode == 0, f"parksim {' '.join(map(str, args))} failed:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
        return r

    return run


@pytest.fixture(scope="session")
def run_command():
    def run(register, argv: list[str]) -> int:
        parser = argparse.ArgumentParser(prog="parksim")
        register(parser.add_subparsers(dest="command"))
        args = parser.parse_args([str(a) for a in argv])
        return args.func(args)

    return run


@pytest.fixture
def one_torch_thread():
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def needs_renderer():
    import os

    from parksim.render import RendererUnavailable, create_context

    try:
        create_context().release()
    except RendererUnavailable as e:
        if os.environ.get("CI"):
            raise
        pytest.skip(f"no headless OpenGL here: {e}")


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory):
    from model.data.synthetic import NpzEpisodeReader, write_synthetic_episode
    from model.presets import get_config
    from model.training.train import train

    d = tmp_path_factory.mktemp("tiny_ckpt")
    eps = d / "eps"
    eps.mkdir()
    for s in range(2):
        write_synthetic_episode(eps / f"ep{s}.npz", s, shots=2, split="train")
    summary = train(get_config("tiny"), eps, d / "run", opener=NpzEpisodeReader, pattern="*.npz", max_steps=2,
                    progress=False, log=lambda *_: None)
    assert summary["steps"] == 2
    return d / "run" / "checkpoint_last.pt"
