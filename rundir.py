"""A run directory's files, and what --resume restores from them: metrics.jsonl and TensorBoard
(Logger); checkpoint.pt, the networks, optimisers, counters and every random generator's state;
the folder's name, never one that another run has."""
import contextlib
import dataclasses
import fcntl
import json
import os
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch


class Logger:
    """Append-only metrics.jsonl plus TensorBoard, one dict of scalars at a time."""

    def __init__(self, run_dir):
        self.path = Path(run_dir) / "metrics.jsonl"
        self._tb = None
        self._tb_dir = Path(run_dir) / "tb"

    def drop_after(self, step):
        """Drop the rows logged after environment step `step`: a resumed run redoes that work,
        so each episode keeps one row (TensorBoard's event files keep both)."""
        if not self.path.exists():
            return
        text = self.path.read_text()
        lines = text.splitlines()
        whole = lines if text.endswith("\n") or not lines else lines[:-1]  # a kill mid-write
        kept = [x for x in whole if x.strip() and json.loads(x).get("env_steps", 0) <= step]
        if len(kept) < len(lines):
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text("".join(x + "\n" for x in kept))
            os.replace(tmp, self.path)
            print(f"metrics.jsonl: dropped {len(lines) - len(kept)} rows logged after the "
                  "checkpoint; that work is redone", file=sys.stderr)

    def write(self, step, scalars):
        with open(self.path, "a") as f:
            f.write(json.dumps({"env_steps": step, **scalars}) + "\n")
        if self._tb is None:
            from torch.utils.tensorboard import SummaryWriter
            self._tb = SummaryWriter(self._tb_dir)
        for k, v in scalars.items():
            if isinstance(v, (int, float)):
                self._tb.add_scalar(k, v, step)

    def close(self):
        if self._tb is not None:
            self._tb.close()


def seed_everything(seed):
    """random, numpy, torch; the environments get dm_control's task_kwargs={'random': seed}."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def global_rng_states():
    """Python's, numpy's and torch's (CUDA's too) global generator states, as checkpoints hold
    them."""
    return {"python": random.getstate(), "numpy_global": np.random.get_state(),
            "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None}


def set_global_rng_states(states):
    random.setstate(states["python"])
    np.random.set_state(states["numpy_global"])
    torch.set_rng_state(states["torch"])
    if states["cuda"] is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])


@contextlib.contextmanager
def kept_global_rngs():
    """Restore the global generators on exit: work inside (building and running an expert
    policy) draws from them without changing what the run draws after."""
    states = global_rng_states()
    try:
        yield
    finally:
        set_global_rng_states(states)


def save_checkpoint(path, agent, counters, rngs, cfg):
    """One file: networks, target network, optimisers, counters, RNG states, config; atomic."""
    state = {"agent": agent.state_dict(), "counters": dict(counters), "config":
             dataclasses.asdict(cfg), "rng": {
                 **global_rng_states(), "numpy": rngs["numpy"].bit_generator.state,
                 "env": rngs["env"].rng_state(), "test_env": rngs["test_env"].rng_state()}}
    tmp = Path(str(path) + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


class CheckpointError(RuntimeError):
    """checkpoint.pt cannot be resumed from; the message names the file and the fix."""


@contextlib.contextmanager
def hold(run_dir):
    """An exclusive lock on RUN_DIR/LOCK (flock) while the block runs, and no longer than this
    process: a second train.py on the same run (a --resume while the run still goes, in another
    shell) stops here instead of writing beside it. The file holds the holder's PID, for the
    message."""
    with open(Path(run_dir) / "LOCK", "a+") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            pid = lock.read().strip() or "unknown"
            raise CheckpointError(f"{run_dir} is being run by another process (PID {pid}); stop "
                                  f"it first (`kill {pid}` saves its checkpoint), then resume "
                                  "it") from None
        lock.truncate(0)
        lock.write(f"{os.getpid()}\n")
        lock.flush()
        yield


def load_checkpoint(path, agent, rngs):
    try:
        state = torch.load(path, map_location=agent.device, weights_only=False)
    except Exception as e:  # truncated, overwritten, not a torch file: all unreadable alike
        raise CheckpointError(
            f"{path} cannot be read ({type(e).__name__}: {str(e).splitlines()[0][:120]}); "
            "train.py writes it atomically, so it was damaged from outside (a full disk, a "
            "partial copy). Start a new run, or restore the file") from e
    if "agent" not in state or "counters" not in state:
        raise CheckpointError(f"{path} is not a checkpoint of train.py or baselines.py (keys "
                              f"{sorted(state)[:6]}); start a new run")
    agent.load_state_dict(state["agent"])
    r = state["rng"]
    set_global_rng_states(r)
    rngs["numpy"].bit_generator.state = r["numpy"]
    rngs["env"].set_rng_state(r["env"])
    rngs["test_env"].set_rng_state(r["test_env"])
    return state["counters"]


def run_name(cfg):
    parts = [getattr(cfg, "agent", None) or cfg.mode, cfg.task, cfg.obs]
    parts += ["sparse"] if cfg.sparse else []
    parts += [cfg.expert, f"s{cfg.seed}", time.strftime("%Y%m%d-%H%M%S")]
    return "_".join(parts)


def new_run_dir(logdir, name):
    """Create a run folder that no other run has: a second run of the same name started in the
    same second gets NAME-2 (it must never resume the first one)."""
    Path(logdir).mkdir(parents=True, exist_ok=True)
    for i in range(1, 10_000):
        run_dir = Path(logdir) / (name if i == 1 else f"{name}-{i}")
        try:
            run_dir.mkdir()  # atomic: two processes cannot both create it
            return run_dir
        except FileExistsError:
            continue
    raise FileExistsError(f"{logdir}: 10,000 runs named {name}; choose another --logdir")
