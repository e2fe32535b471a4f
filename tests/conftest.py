"""Headless rendering for the whole suite: must be set before dm_control is first imported."""
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

torch.set_num_threads(1)  # tiny networks: threads only add overhead


def pytest_configure(config):
    # torch.compile's inductor imports torch.utils.mkldnn, whose TorchScript classes warn that
    # torch.jit.script_method is deprecated (torch 2.13, 14 times in test_baselines.py); fenet
    # has no TorchScript of its own (kaixhin.py silences the same warning of Kaixhin's models)
    config.addinivalue_line("filterwarnings",
                            "ignore:`torch.jit.script_method` is deprecated:DeprecationWarning")
