"""The torch CPU kernels are pinned to AVX2 on import of ``model`` (bitwise the same training on AVX2 and
AVX-512 machines), with the user's own settings and ``PARKSIM_NATIVE_ISA=1`` left alone."""

import os
import subprocess
import sys

import pytest

import model
from model import ISA_VARS, pin_cpu_isa

needs_avx2 = pytest.mark.skipif(not model._has_avx2(), reason="not an x86-64 CPU with AVX2")


@needs_avx2
def test_pins_every_library_when_nothing_is_set():
    env = {}
    assert pin_cpu_isa(env) == ISA_VARS and env == ISA_VARS


@pytest.mark.parametrize("env", [{"PARKSIM_NATIVE_ISA": "1"}, {"ATEN_CPU_CAPABILITY": "default"},
                                 {"MKL_ENABLE_INSTRUCTIONS": "SSE4_2"}])
def test_leaves_the_users_choice_alone(env):
    before = dict(env)
    assert pin_cpu_isa(env) == {} and env == before


@needs_avx2
@pytest.mark.parametrize("native, expect", [(None, "AVX2"), ("1", None)])
def test_torch_runs_the_pinned_kernels_even_when_imported_first(native, expect):
    env = {k: v for k, v in os.environ.items() if k not in ISA_VARS and k != "PARKSIM_NATIVE_ISA"}
    if native:
        env["PARKSIM_NATIVE_ISA"] = native
    code = "import torch, model; print(torch.backends.cpu.get_cpu_capability())"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    cap = out.stdout.strip()
    if expect:
        assert cap == expect
    else:  # the CPU's own choice: whatever torch alone picks
        alone = subprocess.run([sys.executable, "-c", "import torch; print(torch.backends.cpu.get_cpu_capability())"],
                               env=env, capture_output=True, text=True, check=True).stdout.strip()
        assert cap == alone
