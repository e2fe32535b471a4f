"""planning_gap.py: the windows it reads, the model's return of the recorded actions, the CLI."""
import shutil

import numpy as np
import pytest
import torch

import baselines
import planning_gap
import train
from data import record_random
from helpers import saved_run


@pytest.fixture(scope="module")
def experts(tmp_path_factory):
    return record_random("cheetah_run", tmp_path_factory.mktemp("experts"), episodes=2)


@pytest.fixture(scope="module")
def run_dir(experts, tmp_path_factory):
    """A --tiny planet_demos run on cheetah_run from states, untrained: its checkpoint and four
    agent episodes of random actions."""
    folder = tmp_path_factory.mktemp("runs") / "run"
    cfg = baselines.BaselineConfig(tiny=True, agent="planet_demos", task="cheetah_run",
                                   obs="state", expert_dir=str(experts)).resolved()
    saved_run(folder, cfg, baselines.BaselineAgent)
    (folder / "episodes").mkdir()
    record_random("cheetah_run", folder / "episodes", episodes=4, seed=1)
    return folder


def test_windows_end_at_the_last_reward_the_episode_holds():
    # 30 rows, H = 12: row t + 12 holds r_{t+11}, so t <= 17
    assert planning_gap.positions(30, 12, 5) == [10, 15]
    assert planning_gap.positions(30, 12, 1)[-1] == 17
    assert planning_gap.positions(22, 12, 1) == []


def test_actual_sums_the_rewards_after_o_t_and_recorded_is_cems_objective(run_dir):
    cfg, _, agent = train.load_agent(run_dir, baselines.BaselineConfig, baselines.BaselineAgent)
    L, H = 20, 3
    rng = np.random.default_rng(0)
    episode = {"state": rng.normal(size=(L, 17)).astype(np.float32),
               "action": rng.uniform(-1, 1, (L, 6)).astype(np.float32),
               "reward": np.arange(L, dtype=np.float32)}  # row t holds r_{t-1} = t
    planners = [(cfg.candidates, cfg.top_candidates, cfg.optimisation_iters)]
    torch.manual_seed(0)
    errors, rows = planning_gap.measure(agent, episode, "state", H, 4, planners,
                                        torch.Generator().manual_seed(0))
    ts = planning_gap.positions(L, H, 4)
    assert ts == [10, 14] and rows.shape == (2, 3) and errors.shape == (L - 1,)
    # actual: r_t + r_{t+1} + r_{t+2}, in rows t+1..t+3
    assert rows[:, 0].tolist() == [11 + 12 + 13, 15 + 16 + 17]
    # recorded: imagined_return of a_t..a_{t+2} from the filtered (u_t, h_t), the same draws
    batch = agent.batch_to_torch({k: v[None] for k, v in episode.items()}, "state")
    torch.manual_seed(0)  # the draws of u_t in the filter, then in the rollout, as measure's
    with torch.no_grad():
        posts, _ = agent.nets.rssm.observe(
            agent.nets.posterior_input(agent.nets.standardize(batch["obs"])), batch["action"])
        t = ts[0]
        state = baselines.State(*(x[:, t] for x in posts))
        want = baselines.imagined_return(agent.nets, state, batch["action"][:, t + 1:t + 1 + H])
    assert rows[0, 1] == pytest.approx(float(want[0]), rel=1e-5)
    # the reward head at each filtered state against r_{t-1}, squared
    with torch.no_grad():
        reward = agent.nets.reward_mean(baselines.get_feat(posts))[0, 1:]
    np.testing.assert_allclose(errors, ((reward - batch["reward"][0, 1:]) ** 2).numpy(),
                               rtol=1e-5)
    # CEM draws its candidates from the generator given: another seed there, another plan
    torch.manual_seed(0)
    _, other = planning_gap.measure(agent, episode, "state", H, 4, planners,
                                    torch.Generator().manual_seed(1))
    assert rows[:, :2].tolist() == other[:, :2].tolist() and rows[:, 2].tolist() != \
        other[:, 2].tolist()


def test_the_cli_prints_each_runs_agent_and_expert_rows(run_dir, capsys):
    planning_gap.main([str(run_dir), "--episodes", "1", "--every", "3", "--paper-planner"])
    out = capsys.readouterr().out.splitlines()
    assert out[0] == ("run | data | windows | reward squared error | actual | recorded | "
                      "planned 16x2 | planned 1000x10")
    assert [line.split(" | ")[1] for line in out[1:]] == ["agent", "expert"]
    assert all(np.isfinite([float(x) for x in line.split(" | ")[2:]]).all() for line in out[1:])
    bare = run_dir.parent / "bare"  # a copy without its episodes: said, and the expert row kept
    shutil.copytree(run_dir, bare, ignore=shutil.ignore_patterns("episodes"))
    planning_gap.main([str(bare), "--episodes", "1", "--every", "3"])
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"{bare} | agent | 0 | no episodes" and out[2].split(" | ")[1] == "expert"
    with pytest.raises(SystemExit, match="is a run of baselines.py's planet_demos"):
        train.load_agent(run_dir)  # what handover.py and plot.py --beliefs read: FENet runs


def test_runs_that_do_not_plan_are_refused(experts, tmp_path):
    fenet = train.main(["--tiny", "--no-video", "--task", "cheetah_run", "--obs", "state",
                        "--expert-dir", str(experts), "--logdir", str(tmp_path)])
    with pytest.raises(SystemExit, match="is a FENet run of train.py"):
        planning_gap.main([str(fenet)])
    bc = baselines.main(["--agent", "bc_rnn", "--tiny", "--no-video", "--task", "cheetah_run",
                         "--obs", "state", "--expert-dir", str(experts), "--logdir",
                         str(tmp_path)])
    with pytest.raises(SystemExit, match="bc_rnn, which does not plan"):
        planning_gap.main([str(bc)])
    with pytest.raises(SystemExit):
        planning_gap.main([str(bc), "--every", "0"])


def test_gap_is_its_seed(run_dir):
    cfg, _, agent = train.load_agent(run_dir, baselines.BaselineConfig, baselines.BaselineAgent)
    rng = np.random.default_rng(0)
    episode = {"state": rng.normal(size=(20, 17)).astype(np.float32),
               "action": rng.uniform(-1, 1, (20, 6)).astype(np.float32),
               "reward": rng.uniform(0, 1, 20).astype(np.float32)}
    planners = [(cfg.candidates, cfg.top_candidates, cfg.optimisation_iters)]
    means, n = planning_gap.gap(agent, [episode, episode], "state", 3, 4, planners)
    assert n == 4 and set(means) == {"reward squared error", "actual", "recorded",
                                     "planned 16x2"}
    assert planning_gap.gap(agent, [episode, episode], "state", 3, 4, planners, seed=0) == \
        (means, n)  # seed 0 by default, and repeatable
    other, _ = planning_gap.gap(agent, [episode, episode], "state", 3, 4, planners, seed=1)
    assert other["actual"] == means["actual"] and other["planned 16x2"] != means["planned 16x2"]


def test_the_cli_rows_are_gap_of_the_last_agent_and_first_expert_episodes(run_dir, capsys,
                                                                         monkeypatch):
    import dataclasses
    import demonstrations
    import replay
    threads = []
    monkeypatch.setattr(torch, "set_num_threads", threads.append)
    planning_gap.main([f"{run_dir}/", "--episodes", "1", "--every", "4", "--seed", "2",
                       "--threads", "3"])
    assert threads == [3]
    out = capsys.readouterr().out.splitlines()
    cfg, env, agent = train.load_agent(run_dir, baselines.BaselineConfig, baselines.BaselineAgent)
    planners = [(cfg.candidates, cfg.top_candidates, cfg.optimisation_iters)]  # no paper's
    mine = replay.EpisodeDataset(run_dir / "episodes", keys=("state", "action", "reward"))
    expert = demonstrations.expert_dataset(dataclasses.replace(cfg, expert_episodes=1),
                                           "state", (17,), env.action_repeat)
    want = [" | ".join(["run", "data", "windows", "reward squared error", "actual",
                        "recorded", "planned 16x2"])]
    for name, episode in (("agent", mine.episode(len(mine) - 1)), ("expert", expert.episode(0))):
        means, n = planning_gap.gap(agent, [episode], "state", cfg.planning_horizon, 4, planners,
                                    seed=2)
        want.append(" | ".join([str(run_dir), name, str(n), f"{means['reward squared error']:.4f}",
                                *(f"{means[k]:.2f}" for k in ("actual", "recorded",
                                                               "planned 16x2"))]))
    assert out == want
    env.close()


def test_the_cli_defaults_to_three_episodes_a_window_every_24_steps_seed_0_one_thread(
        run_dir, monkeypatch, capsys):
    asked, threads = [], []
    monkeypatch.setattr(torch, "set_num_threads", threads.append)

    def gap(agent, episodes, key, horizon, every, planners, seed):
        asked.append((len(episodes), horizon, every, planners, seed))
        return {"reward squared error": 0.0, "actual": 1.0}, 1
    monkeypatch.setattr(planning_gap, "gap", gap)
    planning_gap.main([str(run_dir)])
    cfg, _, _ = train.load_agent(run_dir, baselines.BaselineConfig, baselines.BaselineAgent)
    plan = [(cfg.candidates, cfg.top_candidates, cfg.optimisation_iters)]  # not the paper's
    # the run's last 3 agent episodes of 4, the expert's 2 (fewer than 3)
    assert asked == [(3, cfg.planning_horizon, 24, plan, 0), (2, cfg.planning_horizon, 24,
                                                              plan, 0)] and threads == [1]
    assert capsys.readouterr().out.splitlines()[1:] == [
        f"{run_dir} | agent | 1 | 0.0000 | 1.00", f"{run_dir} | expert | 1 | 0.0000 | 1.00"]


def test_the_cli_refuses_counts_below_one_and_keeps_its_docstrings_layout(run_dir, capsys,
                                                                          monkeypatch):
    for flag in ("--episodes", "--every", "--threads"):
        with pytest.raises(SystemExit):
            planning_gap.main([str(run_dir), flag, "0"])
        assert f"{flag} 0: give 1 or more" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # was torch's ValueError, after the runs were loaded
        planning_gap.main([str(run_dir), "--seed", str(2**64)])
    assert (f"--seed {2**64}: give 0 to {2**32 - 1} (it seeds torch's draws; every seed here "
            "is below 2^32)") in capsys.readouterr().err
    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit):
        planning_gap.main(["--help"])
    assert "\n    actual        r_t + ... + r_{t+H-1}, the rewards recorded after o_t\n" in (
        capsys.readouterr().out)
