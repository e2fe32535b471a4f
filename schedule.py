"""When a run evaluates (every K-th collected episode and the last) and what its work left
costs: the updates, actions and evaluations still due, and the start-up estimate of their time,
timed on the run's own agent before any expensive work."""
import copy
import sys
import time

import numpy as np
import torch

import replay
import rundir
from fenet import NonFiniteLoss


class Every:
    """True every `every` counts (drqv2's Every): `Every(10)(20)` is True."""

    def __init__(self, every):
        self.every = every

    def __call__(self, count):
        return count > 0 and count % self.every == 0


def evaluation_due(cfg, episode):
    """Test episodes follow every K-th collected episode and the last (K = cfg.eval_every)."""
    return Every(cfg.eval_every)(episode) or episode == cfg.episodes


def evaluations_left(cfg, episodes_done):
    """Evaluations still due after `episodes_done` collected episodes."""
    return sum(evaluation_due(cfg, e) for e in range(episodes_done + 1, cfg.episodes + 1))


def actions_left(cfg, episodes_done, steps, policies):
    """Actions the agent still chooses: `steps` a collected episode, and E test episodes of
    `steps` per test policy at each evaluation still due (seed episodes act at random)."""
    evaluations = evaluations_left(cfg, episodes_done)
    return (cfg.episodes - episodes_done + evaluations * cfg.eval_episodes * policies) * steps


def duration(seconds):
    """A run's time as people read it: '40 s' under a minute, '5 min' under an hour, else hours
    to the tenth ('5.3 h'); never '0.0 h' for a short run."""
    if seconds < 59.5:
        return f"{seconds:.0f} s"
    if seconds < 3570:  # 59.5 min: rounds to 60 min, so as hours
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def estimate_cost(run):
    """Time an update on a synthetic batch, then put the agent, its optimisers and the global
    generators back as they were; print the whole run's cost, on its own line, before any
    recording or seed episode. A first update carries one-time costs, so one under 10 s is
    followed by a second, the one timed; then the agent's act() on a blank observation, which
    for PlaNet is a whole CEM plan and can cost more than the updates. Returns seconds per
    update."""
    cfg, agent = run.cfg, run.agent
    datasets = run.datasets_of(0)
    chunks = replay.random_chunks(cfg.batch_size, cfg.chunk_length, run.obs_shape,
                                  run.env.action_dim)
    batch = agent.batch_to_torch(chunks, run.key)
    saved = copy.deepcopy(agent.state_dict())
    with rundir.kept_global_rngs():
        try:
            for _ in range(2):
                t = time.perf_counter()
                agent.update(batch, batch, datasets)
                if run.device == "cuda":
                    torch.cuda.synchronize()
                seconds = time.perf_counter() - t
                if seconds >= 10:  # a long update: the first is close enough
                    break
        except NonFiniteLoss:  # on random data: no estimate; real data will tell
            print("estimate: skipped (a loss was not finite on a synthetic batch)",
                  file=sys.stderr)
            return None
        finally:
            agent.load_state_dict(saved)
        per_action = time_acting(run)
    updates = (cfg.episodes - run.counters["episode"]) * cfg.collect_interval
    actions = actions_left(cfg, run.counters["episode"], run.env.max_steps,
                           len(agent.test_policies))
    total_s = seconds * updates + per_action * actions
    advice = (" Use a GPU (--device cuda), or --obs state for CPU experiments, or --tiny for a "
              "first look." if run.device == "cpu" and cfg.obs == "pixels" and total_s > 24 * 3600
              else "")
    print(f"estimate: {seconds:.2f} s per update and {per_action:.3f} s per action on "
          f"{run.device}, so {updates} updates and {actions} actions (collected and test "
          f"episodes) take about {duration(total_s)} (the simulator comes on top).{advice}",
          file=sys.stderr)
    return seconds


def time_acting(run, budget_s=1.0, most=5):
    """Seconds per act() on a blank observation, after one untimed call: the mean of up to
    `most` calls, stopping once they took `budget_s`. Leaves the agent reset."""
    agent = run.agent
    obs = np.zeros(run.obs_shape, np.uint8 if run.key == "image" else np.float32)
    agent.reset()
    agent.act(obs, False)
    t, calls = time.perf_counter(), 0
    while calls < most and (calls == 0 or time.perf_counter() - t < budget_s):
        agent.act(obs, False)
        calls += 1  # act() returns numpy: the device has finished
    seconds = (time.perf_counter() - t) / calls
    agent.reset()
    return seconds
