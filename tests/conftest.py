"""Headless rendering for the whole suite: must be set before dm_control is first imported."""
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

torch.set_num_threads(1)  # tiny networks: threads only add overhead
