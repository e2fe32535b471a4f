"""schedule.py: when a run evaluates, the evaluations and actions it has left, and the start-up
estimate of their cost (on a fake clock, so every printed number is known exactly)."""
import types

import numpy as np
import pytest
import torch

import config as config_lib
import schedule
from fenet import NonFiniteLoss


def test_every_is_true_at_positive_multiples_only():
    every = schedule.Every(10)
    assert [c for c in range(0, 41) if every(c)] == [10, 20, 30, 40]
    assert [c for c in range(0, 4) if schedule.Every(1)(c)] == [1, 2, 3]


def test_evaluations_follow_every_kth_episode_and_the_last():
    cfg = config_lib.Config(episodes=25, eval_every=10)
    assert [e for e in range(0, 26) if schedule.evaluation_due(cfg, e)] == [10, 20, 25]
    assert [schedule.evaluations_left(cfg, done) for done in (0, 9, 10, 20, 24, 25)] == \
        [3, 3, 2, 1, 1, 0]
    odd = config_lib.Config(episodes=19, eval_every=10)  # the count stops at the last episode
    assert schedule.evaluations_left(odd, 0) == 2  # at 10 and 19, not at 20


def test_actions_left_counts_collected_and_test_episodes():
    cfg = config_lib.Config(episodes=30, eval_every=10, eval_episodes=10)
    # evaluations after episodes 10, 20, 30; two test policies (FENet's posterior and prior)
    assert schedule.actions_left(cfg, 0, 500, 2) == (30 + 3 * 10 * 2) * 500
    assert schedule.actions_left(cfg, 25, 500, 1) == (5 + 1 * 10) * 500
    assert schedule.actions_left(cfg, 30, 500, 2) == 0
    short = config_lib.Config(episodes=25, eval_every=10, eval_episodes=3)
    assert schedule.actions_left(short, 0, 250, 1) == (25 + 3 * 3) * 250  # at 10, 20 and the last


class Clock:
    """schedule's `time`: perf_counter reads a clock that only the fake agent moves."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        return self.now


class FakeAgent:
    """An agent whose update and act take the given seconds on the clock; `update_s` lists the
    updates' times in turn. Records what the estimate did to it."""

    def __init__(self, clock, update_s, act_s, first_act_s=None, fail=False):
        self.clock, self.update_s, self.act_s = clock, list(update_s), act_s
        self.first_act_s, self.fail = first_act_s, fail
        self.weight = torch.zeros(1)
        self.updates = self.acts = self.resets = 0
        self.test_policies = {"posterior": None, "prior": None}
        self.obs_shape = (5,)

    def state_dict(self):
        return {"weight": self.weight}

    def load_state_dict(self, state):
        self.weight = state["weight"].clone()

    def batch_to_torch(self, chunks, key):
        assert key == "state"
        assert chunks[key].shape == (3, 4, 5)  # B, L, state size of the fake config
        return chunks

    def update(self, batch_e, batch_a, datasets):
        # the synthetic batch as both replays' and the first episode's datasets
        assert batch_e is batch_a and batch_e["state"].shape == (3, 4, 5)
        assert datasets == {"expert", "agent"}
        self.weight += 1  # an update changes the agent; the estimate must undo it
        torch.rand(1), np.random.rand()  # and draws from the global generators
        if self.fail:
            raise NonFiniteLoss("loss/F_t")
        self.clock.now += self.update_s[self.updates]
        self.updates += 1

    def reset(self):
        self.resets += 1

    def act(self, obs, explore):
        assert obs.shape == self.obs_shape and not obs.any() and explore is False
        assert obs.dtype == (np.uint8 if len(obs.shape) == 3 else np.float32)
        self.clock.now += self.first_act_s if (self.acts == 0 and self.first_act_s) \
            else self.act_s
        self.acts += 1
        return np.zeros(2)


def fake_run(agent, obs="state", device="cpu", episodes=30, done=10):
    cfg = types.SimpleNamespace(batch_size=3, chunk_length=4, episodes=episodes,
                                collect_interval=100, obs=obs, eval_every=10, eval_episodes=10)

    def datasets_of(episode):
        assert episode == 0  # the estimate's update reads what the first episode's would
        return {"expert", "agent"}
    return types.SimpleNamespace(cfg=cfg, agent=agent, datasets_of=datasets_of,
                                 obs_shape=(5,), key="state", device=device,
                                 env=types.SimpleNamespace(action_dim=2, max_steps=500),
                                 counters={"episode": done})


@pytest.fixture
def clock(monkeypatch):
    clock = Clock()
    monkeypatch.setattr(schedule, "time", clock)
    return clock


def test_the_estimate_times_the_second_update_and_prints_the_hours_left(clock, capsys):
    agent = FakeAgent(clock, update_s=[4.0, 2.0], act_s=0.5)
    torch.manual_seed(0), np.random.seed(0)
    before = torch.rand(1), np.random.rand()
    torch.manual_seed(0), np.random.seed(0)
    assert schedule.estimate_cost(fake_run(agent)) == 2.0  # the first carries one-time costs
    assert (torch.rand(1), np.random.rand()) == before  # the global generators as they were
    assert agent.updates == 2 and float(agent.weight) == 0.0  # the agent as it was
    # 20 episodes x 100 updates of 2 s; (20 + 2 evaluations x 10 x 2 policies) x 500 actions
    # of 0.5 s: (4000 + 15000) / 3600 = 5.28 h
    err = capsys.readouterr().err
    assert ("estimate: 2.00 s per update and 0.500 s per action on cpu, so 2000 updates and "
            "30000 actions (collected and test episodes) take about 5.3 h (the simulator comes "
            "on top).\n") in err  # and no advice
    assert "Use a GPU" not in err


def test_a_first_update_of_10_s_or_more_is_the_one_timed(clock, capsys):
    agent = FakeAgent(clock, update_s=[10.0, 1.0], act_s=0.5)
    assert schedule.estimate_cost(fake_run(agent)) == 10.0
    assert agent.updates == 1
    capsys.readouterr()
    # 2000 updates of 1800 s, actions of no time: 1000.0 h, to the tenth of an hour
    schedule.estimate_cost(fake_run(FakeAgent(clock, update_s=[1800.0], act_s=0.0)))
    assert "2000 updates and 30000 actions (collected and test episodes) take about 1000.0 h" \
        in capsys.readouterr().err


def test_a_duration_reads_in_seconds_minutes_or_hours_by_its_size():
    assert [schedule.duration(s) for s in (0.2, 59.4, 59.5, 90, 3569, 3570, 19000)] == \
        ["0 s", "59 s", "1 min", "2 min", "59 min", "1.0 h", "5.3 h"]


def test_a_short_run_is_estimated_in_minutes_not_as_0_0_h(clock, capsys):
    # 2000 updates of 0.1 s and 30000 actions of 0.004 s: 200 + 120 = 320 s, 5.3 min
    schedule.estimate_cost(fake_run(FakeAgent(clock, update_s=[0.1, 0.1], act_s=0.004)))
    assert "30000 actions (collected and test episodes) take about 5 min (the simulator" \
        in capsys.readouterr().err


def test_a_long_pixel_run_on_the_cpu_is_told_of_the_faster_ways(clock, capsys, monkeypatch):
    synced = []
    monkeypatch.setattr(torch.cuda, "synchronize", lambda: synced.append(1))
    agent = FakeAgent(clock, update_s=[50.0], act_s=1.0)  # 2000 x 50 s alone is 27.8 h
    schedule.estimate_cost(fake_run(agent, obs="pixels"))
    assert ("(the simulator comes on top). Use a GPU (--device cuda), or --obs state for CPU "
            "experiments, or --tiny for a first look.\n") in capsys.readouterr().err
    # over 24 h, not at it: 1600 updates (16 episodes left) of 54 s are 24 h, of 55.125 s 24.5 h
    for update_s, told in ((54.0, False), (55.125, True)):
        schedule.estimate_cost(fake_run(FakeAgent(clock, [update_s], 0.0), obs="pixels",
                                        done=14))
        assert ("Use a GPU" in capsys.readouterr().err) == told
    for run in (fake_run(FakeAgent(clock, [50.0], 1.0), obs="pixels", device="cuda"),
                fake_run(FakeAgent(clock, [50.0], 1.0), obs="state"),
                fake_run(FakeAgent(clock, [1.0, 1.0], 0.01), obs="pixels")):  # 0.6 h
        schedule.estimate_cost(run)
        assert "Use a GPU" not in capsys.readouterr().err
    assert len(synced) == 1  # a CUDA update is timed to its end: the cuda run's one update


def test_an_update_not_finite_on_random_data_skips_the_estimate_and_keeps_the_agent(clock,
                                                                                      capsys):
    agent = FakeAgent(clock, update_s=[1.0], act_s=0.5, fail=True)
    assert schedule.estimate_cost(fake_run(agent)) is None
    assert capsys.readouterr().err == \
        "estimate: skipped (a loss was not finite on a synthetic batch)\n"
    assert float(agent.weight) == 0.0 and agent.acts == 0


def test_acting_is_timed_after_one_untimed_call_within_the_budget(clock):
    # the untimed first call (a compile, say) is left out of the mean
    agent = FakeAgent(clock, update_s=[], act_s=0.25, first_act_s=7.0)
    run = fake_run(agent)
    assert schedule.time_acting(run) == 0.25  # defaults: a budget of 1 s, at most 5 calls
    assert agent.acts == 1 + 4  # 0.25, 0.5, 0.75 are under the budget, 1.0 is not
    assert agent.resets == 2  # before and after: the agent is left reset
    fast = FakeAgent(clock, update_s=[], act_s=0.01)
    assert schedule.time_acting(fake_run(fast)) == pytest.approx(0.01)
    assert fast.acts == 1 + 5  # at most `most` timed calls
    slow = FakeAgent(clock, update_s=[], act_s=3.0)
    assert schedule.time_acting(fake_run(slow), budget_s=1.0) == pytest.approx(3.0)
    assert slow.acts == 1 + 1  # at least one timed call
    pixels = FakeAgent(clock, update_s=[], act_s=0.5)
    pixels.obs_shape = (4, 4, 3)  # a blank frame of uint8
    schedule.time_acting(types.SimpleNamespace(agent=pixels, obs_shape=(4, 4, 3), key="image"))
    assert pixels.acts == 1 + 2
