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
    assert "has no sparse_reward key; its rewards stay dense" in capsys.readouterr().err


def test_fewer_episodes_than_n_are_all_used_with_a_warning(tmp_path, capsys):
    cfg = config_lib.Config(task="cheetah_run", expert_dir=str(expert_folder(tmp_path)),
                            expert_episodes=3)
    assert len(demonstrations.expert_dataset(cfg, "state", (17,), 4)) == 2
    assert "holds 2 expert episodes, fewer than N=3; using them all" in capsys.readouterr().err
    cfg = config_lib.Config(task="cheetah_run", expert_dir=str(tmp_path), expert_episodes=1)
    assert len(demonstrations.expert_dataset(cfg, "state", (17,), 4)) == 1  # the first N
    assert "warning" not in capsys.readouterr().err
