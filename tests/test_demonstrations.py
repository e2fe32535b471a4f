"""demonstrations.py: D_E as a run reads it. Under --sparse an expert episode's rewards are its
recorded sparse rewards (experts.py keeps both kinds), which PlaNet with demonstrations learns
its reward model from; F_IL reads no reward."""
import numpy as np
import pytest

import config as config_lib
import demonstrations
import replay


def expert_folder(path, sparse=True, episodes=2, T=6):
    for i in range(episodes):
        ep = {"action": np.zeros((T + 1, 6), np.float32), "discount": np.ones(T + 1, np.float32),
              "is_first": np.arange(T + 1) == 0, "is_last": np.arange(T + 1) == T,
              "is_terminal": np.zeros(T + 1, bool),
              "state": np.zeros((T + 1, 17), np.float32),
              "reward": np.full(T + 1, 0.5, np.float32), "dense_reward": np.full(T + 1, 0.5,
                                                                                np.float32),
              "task": np.array("cheetah_run"), "action_repeat": np.array(4)}
        if sparse:
            ep["sparse_reward"] = np.arange(T + 1, dtype=np.float32) % 2  # unlike the dense
        replay.save_episode(path / f"{i:06d}.npz", ep)
    return path


@pytest.mark.parametrize("sparse", [False, True])
def test_a_sparse_run_reads_the_recorded_sparse_rewards_as_r(tmp_path, sparse, capsys):
    cfg = config_lib.Config(task="cheetah_run", expert_dir=str(expert_folder(tmp_path)),
                            expert_episodes=2, sparse=sparse)
    data = demonstrations.expert_dataset(cfg, "state", (17,), 4)
    assert len(data) == 2 and set(data.episode(1)) == {"state", "action", "reward"}
    expected = np.arange(7) % 2 if sparse else np.full(7, 0.5)
    for i in range(2):
        np.testing.assert_array_equal(data.episode(i)["reward"], expected)
    assert "warning" not in capsys.readouterr().err


def test_a_sparse_run_on_episodes_without_sparse_rewards_warns_and_keeps_them_dense(tmp_path,
                                                                                     capsys):
    cfg = config_lib.Config(task="cheetah_run", sparse=True, expert_episodes=2,
                            expert_dir=str(expert_folder(tmp_path, sparse=False)))
    data = demonstrations.expert_dataset(cfg, "state", (17,), 4)
    np.testing.assert_array_equal(data.episode(0)["reward"], np.full(7, 0.5))
    assert capsys.readouterr().err == (f"warning: {tmp_path} has no sparse_reward key; its "
                                       "rewards stay dense (F_IL does not use them; planet_demos "
                                       "does)\n")


def test_fewer_episodes_than_n_are_all_used_with_a_warning(tmp_path, capsys):
    cfg = config_lib.Config(task="cheetah_run", expert_dir=str(expert_folder(tmp_path)),
                            expert_episodes=3)
    assert len(demonstrations.expert_dataset(cfg, "state", (17,), 4)) == 2
    assert "holds 2 expert episodes, fewer than N=3; using them all" in capsys.readouterr().err
    cfg = config_lib.Config(task="cheetah_run", expert_dir=str(tmp_path), expert_episodes=1)
    assert len(demonstrations.expert_dataset(cfg, "state", (17,), 4)) == 1  # the first N
    assert "warning" not in capsys.readouterr().err


def test_an_empty_or_missing_expert_dir_names_the_recording_command(tmp_path):
    for folder, why in ((tmp_path / "nope", "no such directory"),
                        (tmp_path, "no .npz episodes there")):
        cfg = config_lib.Config(task="walker_walk", expert="suboptimal", expert_episodes=7,
                                expert_dir=str(folder))
        with pytest.raises(FileNotFoundError) as e:
            demonstrations.check_source(cfg)
        assert str(e.value) == (f"--expert-dir {folder}: {why}. Record some with `python "
                                "experts.py record --task walker_walk --expert suboptimal "
                                f"--episodes 7 --out {folder}`")


def test_episodes_of_another_task_repeat_or_shape_are_refused_by_name(tmp_path):
    path = expert_folder(tmp_path, episodes=1)  # cheetah_run, action repeat 4, states (17,)
    ep = replay.load_episode(path / "000000.npz")
    fix = "give --expert-dir a folder of {} episodes, or leave it out to record them"
    cases = {("walker_walk", 2, "state", (17,)): f"{path}: expert episodes of cheetah_run "
             f"(action repeat 4), but this run is walker_walk (action repeat 2); "
             + fix.format("walker_walk"),
             ("cheetah_run", 2, "state", (17,)): f"{path}: expert episodes of cheetah_run "
             f"(action repeat 4), but this run is cheetah_run (action repeat 2); "
             + fix.format("cheetah_run"),
             ("cheetah_run", 4, "state", (24,)): f"{path}: expert 'state' observations of "
             f"shape (17,), but this run's cheetah_run gives (24,); " + fix.format("cheetah_run")}
    for (task, repeat, key, shape), message in cases.items():
        with pytest.raises(replay.EpisodeError) as e:
            demonstrations.check_origin(path, ep, task, repeat, key, shape)
        assert str(e.value) == message
    # what the run does not know, or the episodes lack, is not checked
    demonstrations.check_origin(path, ep, "cheetah_run", None, "state", (17,))
    demonstrations.check_origin(path, ep, "cheetah_run", 4, "state", None)
    demonstrations.check_origin(path, ep, "cheetah_run", 4, "image", (64, 64, 3))
    # check_source applies them to the folder's first episode, before a run records anything
    cfg = config_lib.Config(task="walker_walk", expert_dir=str(path), expert_episodes=1)
    demonstrations.check_source(cfg)  # no key: only the folder
    with pytest.raises(replay.EpisodeError, match="expert episodes of cheetah_run"):
        demonstrations.check_source(cfg, "state", (17,), 2)


def test_episodes_without_their_origin_are_taken_for_the_run_s_with_a_warning(tmp_path,
                                                                             capsys):
    ep = {"action": np.zeros((3, 6), np.float32), "state": np.zeros((3, 17), np.float32)}
    demonstrations.check_origin(tmp_path, ep, "walker_walk", 2, "state", (17,))
    assert capsys.readouterr().err == (f"warning: {tmp_path}: the episodes do not record their "
                                       "task and action repeat; taking them for walker_walk\n")
    demonstrations.check_origin(tmp_path, ep, "walker_walk", 2, "state", (17,), warn=False)
    assert capsys.readouterr().err == ""
    with pytest.raises(replay.EpisodeError, match="of shape \\(17,\\)"):  # the shape still is
        demonstrations.check_origin(tmp_path, ep, "walker_walk", 2, "state", (24,), warn=False)


def test_the_cache_of_recorded_demonstrations_is_checked_like_a_given_folder(tmp_path,
                                                                            monkeypatch, capsys):
    import experts
    cache = expert_folder(tmp_path / "cache", episodes=1)
    # unmarked episodes in the cache: check_source warns of nothing (expert_dataset will)
    unmarked = tmp_path / "unmarked"
    unmarked.mkdir()
    ep = replay.load_episode(cache / "000000.npz")
    replay.save_episode(unmarked / "000000.npz",
                        {k: v for k, v in ep.items() if k not in ("task", "action_repeat")})
    asked = []
    monkeypatch.setattr(experts, "missing_demonstrations",
                        lambda *a, **k: asked.append((a, k)) or 0)
    monkeypatch.setattr(experts, "default_data_dir", lambda task, expert, steps: cache)
    cfg = config_lib.Config(task="cheetah_run", expert="suboptimal", expert_episodes=3,
                            max_episode_steps=20)
    demonstrations.check_source(cfg, "state", (17,), 4)
    assert asked == [(("cheetah_run", "suboptimal", 3), {"max_steps": 20})]
    for args, message in ((("state", (17,), 2), "(action repeat 4), but this run is cheetah_run "
                                                 "(action repeat 2)"),
                          (("state", (24,), 4), "observations of shape (17,), but this run's")):
        with pytest.raises(replay.EpisodeError) as e:
            demonstrations.check_source(cfg, *args)
        assert str(e.value).startswith(f"{cache}: ") and message in str(e.value)
    monkeypatch.setattr(experts, "default_data_dir", lambda task, expert, steps: unmarked)
    capsys.readouterr()
    demonstrations.check_source(cfg, "state", (17,), 4)
    assert capsys.readouterr().err == ""


def test_expert_dataset_refuses_another_origin_from_its_only_episode(tmp_path, capsys):
    path = expert_folder(tmp_path, episodes=1)
    good = config_lib.Config(task="cheetah_run", expert_dir=str(path), expert_episodes=1)
    assert len(demonstrations.expert_dataset(good, "state", (17,), 4)) == 1
    for cfg_task, key, shape, repeat, message in (
            ("walker_walk", "state", (17,), 4, "expert episodes of cheetah_run"),
            ("cheetah_run", "state", (17,), 2, "but this run is cheetah_run (action repeat 2)"),
            ("cheetah_run", "state", (24,), 4, "observations of shape (17,)")):
        cfg = config_lib.Config(task=cfg_task, expert_dir=str(path), expert_episodes=1)
        with pytest.raises(replay.EpisodeError) as e:
            demonstrations.expert_dataset(cfg, key, shape, repeat)
        assert str(e.value).startswith(f"{path}: ") and message in str(e.value)


def test_an_origin_without_its_action_repeat_is_checked_by_task_alone(tmp_path):
    ep = {"action": np.zeros((3, 6), np.float32), "state": np.zeros((3, 17), np.float32),
          "task": np.array("cheetah_run")}
    demonstrations.check_origin(tmp_path, ep, "cheetah_run", 4, "state", (17,))  # accepted
    with pytest.raises(replay.EpisodeError, match=r"of cheetah_run \(action repeat \?\), but "
                                                  r"this run is walker_walk \(action repeat 2\)"):
        demonstrations.check_origin(tmp_path, ep, "walker_walk", 2, "state", (17,))


def test_the_cache_is_asked_for_the_runs_task_expert_length_and_count(tmp_path, monkeypatch):
    import random

    import experts
    cache = expert_folder(tmp_path / "cache", episodes=3)
    asked = []
    monkeypatch.setattr(experts, "missing_demonstrations", lambda *a, **k: 0)
    monkeypatch.setattr(experts, "default_data_dir",
                        lambda *a: asked.append(("cache of", a)) or cache)

    def ensure(*a, **k):
        random.random()  # recording draws: the run's own streams must not see it
        asked.append(("ensure", a, k))
        return cache
    monkeypatch.setattr(experts, "ensure_demonstrations", ensure)
    cfg = config_lib.Config(task="cheetah_run", expert="suboptimal", expert_episodes=2,
                            max_episode_steps=6)
    random.seed(5)
    data = demonstrations.expert_dataset(cfg, "state", (17,), 4)
    assert random.random() == (random.seed(5) or random.random())
    assert len(data) == 2 and asked == [
        ("cache of", ("cheetah_run", "suboptimal", 6)),  # check_source, before anything else
        ("ensure", ("cheetah_run", "suboptimal", 2), {"max_steps": 6})]


def test_missing_demonstrations_are_fine_where_the_policy_to_record_them_is_shipped(
        monkeypatch):
    import experts
    asked = []
    monkeypatch.setattr(experts, "missing_demonstrations", lambda *a, **k: 3)
    monkeypatch.setattr(experts, "load_policy", lambda *a: asked.append(a))
    cfg = config_lib.Config(task="walker_walk", expert="suboptimal")
    demonstrations.check_source(cfg, "state", (24,), 2)  # nothing recorded yet: nothing to check
    assert asked == [("walker_walk", "suboptimal")]

    def missing(*a):
        raise experts.MissingPolicyError("python experts.py train --task walker_walk")
    monkeypatch.setattr(experts, "load_policy", missing)
    with pytest.raises(experts.MissingPolicyError, match="experts.py train"):
        demonstrations.check_source(cfg, "state", (24,), 2)
