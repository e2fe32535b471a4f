"""Headless rendering for the whole suite (set before dm_control is first imported), and the
shared fixtures."""
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)  # tiny networks: threads only add overhead


def pytest_configure(config):
    # torch.compile's inductor imports torch.utils.mkldnn, whose TorchScript classes warn that
    # torch.jit.script_method is deprecated (torch 2.13, 14 times in test_baselines.py); fenet
    # has no TorchScript of its own (kaixhin.py silences the same warning of Kaixhin's models)
    config.addinivalue_line("filterwarnings",
                            "ignore:`torch.jit.script_method` is deprecated:DeprecationWarning")


@pytest.fixture
def stop_handler(monkeypatch):
    """The handler runtime.stop_on_sigterm makes, not installed (SIGINT ignored, as in a
    background job), for a test to call where the signal would come; no stop asked yet."""
    import signal
    import runtime
    installed = {}
    monkeypatch.setattr(runtime.signal, "signal", lambda sig, fn: installed.setdefault(sig, fn))
    monkeypatch.setattr(runtime.signal, "getsignal", lambda sig: signal.SIG_IGN)
    monkeypatch.setattr(runtime, "_stop_asked", False)
    runtime.stop_on_sigterm()
    return lambda: installed[signal.SIGTERM](signal.SIGTERM, None)
