import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import envs


@pytest.mark.parametrize("task,repeat,steps", [("cheetah_run", 4, 250), ("walker_walk", 2, 500)])
def test_episode_length_follows_action_repeat(task, repeat, steps):
    env = envs.make(task, obs="state", render=False)
    assert env.action_repeat == repeat and env.max_steps == steps
    env.reset()
    n, row = 0, {"is_last": False}
    while not row["is_last"]:
        row = env.step(np.zeros(env.action_dim))
        n += 1
    assert n == steps
    assert not row["is_terminal"]  # the time limit is not a termination


def test_paper_defaults_for_quadruped_and_other_domains():
    assert envs.default_action_repeat("quadruped_walk") == 2
    assert envs.default_action_repeat("cartpole_swingup") == 8
    assert envs.default_action_repeat("acrobot_swingup") == envs.DEFAULT_ACTION_REPEAT
    assert envs.CAMERA.get("quadruped") == 2


def test_both_observation_kinds_every_step():
    env = envs.make("walker_walk", obs="pixels", seed=1)
    for row in (env.reset(), env.step(np.zeros(env.action_dim))):
        assert row["image"].shape == (64, 64, 3) and row["image"].dtype == np.uint8
        assert row["state"].shape == (24,) and row["state"].dtype == np.float32
        assert row["image"].std() > 0  # a real picture, not a blank buffer
    assert env.state_dim == 24


def test_image_size_argument():
    env = envs.make("cheetah_run", size=32)
    assert env.reset()["image"].shape == (32, 32, 3)


def test_fast_render_close_to_default_quality():
    fast, slow = envs.make("walker_walk", seed=3), envs.make("walker_walk", seed=3,
                                                              fast_render=False)
    a, b = fast.reset()["image"].astype(float), slow.reset()["image"].astype(float)
    assert 0 < np.abs(a - b).mean() < 8  # shadows differ a little, the scene is the same


@pytest.mark.parametrize("rewards,expected", [([0.2, 0.49], 0.0), ([0.5, 0.3], 0.5),
                                              ([0.7, 0.9, 0.1, 0.6], 2.2), ([1.0], 1.0)])
def test_sparse_transform_per_simulator_step(rewards, expected):
    assert envs.sparse_reward(rewards) == pytest.approx(expected)


def test_sparse_env_reward_matches_dense_simulator_rewards():
    env = envs.make("walker_walk", obs="state", sparse=True, seed=0, render=False)
    env.reset()
    for _ in range(5):
        row = env.step(np.zeros(env.action_dim))
        # summing <= R per-step rewards each in [0, 1]: sparse <= dense, and 0 if dense < 0.5
        assert row["reward"] <= row["dense_reward"] + 1e-6
        if row["dense_reward"] < 0.5:
            assert row["reward"] == 0.0


def test_seed_gives_identical_first_observation():
    a, b, c = (envs.make("cheetah_run", seed=s).reset() for s in (7, 7, 8))
    np.testing.assert_array_equal(a["image"], b["image"])
    np.testing.assert_array_equal(a["state"], b["state"])
    assert not np.array_equal(a["state"], c["state"])


def test_unknown_task_lists_valid_tasks():
    with pytest.raises(ValueError, match="unknown task 'walker_fly'.*walker_stand, walker_walk"):
        envs.make("walker_fly")


def test_bad_actions():
    env = envs.make("cheetah_run", obs="state", render=False)
    env.reset()
    with pytest.raises(ValueError, match="action shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.full(env.action_dim, np.nan))
    env.step(np.full(env.action_dim, 5.0))  # clipped to [-1, 1], documented


def test_max_steps_shortens_episode():
    env = envs.make("cheetah_run", obs="state", render=False, max_steps=3)
    env.reset()
    assert [env.step(np.zeros(6))["is_last"] for _ in range(3)] == [False, False, True]


def _steps_seen(env):
    """Wrap the task's own step: the list returned fills with (action, time step) of each
    simulator step (R per agent step), as the task received and returned them."""
    seen, step = [], env._env.step

    def spy(action):
        ts = step(action)
        seen.append((action, ts))
        return ts
    env._env.step = spy
    return seen


def test_actions_in_unit_box_map_onto_domain_bounds_and_beyond_it_are_clipped():
    env = envs.make("quadruped_walk", obs="state", render=False)  # bounds [-1, 1.1], [-.8, .8]
    env.reset()
    seen = _steps_seen(env)
    for a in (1.0, 5.0, -5.0):  # R = 2 simulator steps each
        env.step(np.full(env.action_dim, a))
    spec = env._env.action_spec()
    np.testing.assert_allclose(seen[0][0], spec.maximum)
    np.testing.assert_allclose(seen[2][0], spec.maximum)
    np.testing.assert_allclose(seen[4][0], spec.minimum)


@pytest.mark.parametrize("backend", ["glfw", "nonsense", ""])
def test_rendering_failure_says_what_to_install(backend):
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"} | {"MUJOCO_GL": backend}
    code = "import envs; envs.use_headless_gl(); envs.make('cheetah_run').reset()"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1], timeout=120)
    assert out.returncode != 0
    assert "MUJOCO_GL=egl" in out.stderr and "apt-get install libegl1" in out.stderr
    assert f"(MUJOCO_GL={backend!r}" in out.stderr
    # dm_control reads "" as glfw: the user's choice, kept, and the message says what it meant
    assert ("reads an empty MUJOCO_GL as glfw" in out.stderr) == (backend == "")


def test_state_index_finds_a_scalar_observation():
    env = envs.make("quadruped_walk", obs="state", render=False, seed=0)
    row = env.reset()
    i = env.state_index("torso_upright")
    assert row["state"][i] == pytest.approx(env._env.physics.torso_upright(), abs=1e-6)
    with pytest.raises(ValueError, match="not an observation"):
        env.state_index("height")
    with pytest.raises(ValueError, match="values, not one"):
        env.state_index("imu")


def test_simulate_replays_step_from_a_saved_physics_state():
    env = envs.make("quadruped_walk", obs="state", render=False, seed=0)
    env.reset()
    for _ in range(5):
        env.step(np.zeros(env.action_dim))
    saved = env.physics.get_state().copy()
    actions = np.random.default_rng(0).uniform(-1.2, 1.2, (4, env.action_dim))  # some clipped
    for a in actions:
        env.step(a)
    qpos = env.physics.data.qpos.copy()
    np.testing.assert_allclose(env.simulate(saved, actions).data.qpos, qpos, atol=1e-9)
    assert not np.allclose(env.simulate(saved, actions[:3]).data.qpos, qpos, atol=1e-6)


def test_a_missing_package_is_reported_as_such_not_as_rendering(monkeypatch):
    monkeypatch.setitem(sys.modules, "dm_control", None)
    with pytest.raises(envs.SetupError) as e:
        envs._suite()
    assert str(e.value) == ("Python package 'dm_control' is not installed (needed by "
                            "dm_control); run `pip install -r requirements.txt`")


@pytest.mark.parametrize("gl, shown", [
    (None, "MUJOCO_GL=None; error: no display"),
    ("egl", "MUJOCO_GL='egl'; error: no display"),
    ("", "MUJOCO_GL=''; dm_control reads an empty MUJOCO_GL as glfw: unset it or set it to egl; "
         "error: no display")])
def test_a_rendering_error_names_the_users_backend_and_what_failed(monkeypatch, gl, shown):
    # in this process, where mutmut can reach it (the test above runs a child)
    if gl is None:
        monkeypatch.delenv("MUJOCO_GL", raising=False)
    else:
        monkeypatch.setenv("MUJOCO_GL", gl)
    error = envs._render_error(RuntimeError("no display"))
    assert isinstance(error, envs.SetupError)
    assert str(error) == f"{envs.HEADLESS_HELP} ({shown})"


def test_a_failing_import_or_camera_gets_the_rendering_advice_in_process(monkeypatch):
    import builtins
    real_import = builtins.__import__

    def failing_import(name, *args, **kwargs):
        if name == "dm_control":
            raise RuntimeError("gl context failed")
        return real_import(name, *args, **kwargs)

    monkeypatch.setenv("MUJOCO_GL", "egl")
    with monkeypatch.context() as m:
        m.setattr(builtins, "__import__", failing_import)
        with pytest.raises(envs.SetupError) as e:
            envs._suite()
    assert str(e.value).endswith("(MUJOCO_GL='egl'; error: gl context failed)")
    assert isinstance(e.value.__cause__, RuntimeError)
    from dm_control.mujoco import engine
    env = envs.make("cheetah_run", obs="state", render=False)

    def failing_camera(*args):
        raise ValueError("no EGL device")

    monkeypatch.setattr(engine, "Camera", failing_camera)
    with pytest.raises(envs.SetupError) as e:
        env.render()
    assert str(e.value).endswith("(MUJOCO_GL='egl'; error: no EGL device)")
    assert isinstance(e.value.__cause__, ValueError)
    env.close()


def test_the_settotalmass_warning_is_filtered_from_absl_once(monkeypatch):
    import logging
    absl = logging.getLogger("absl")
    monkeypatch.setattr(absl, "filters", [])
    envs._suite()
    envs._suite()
    assert absl.filters == [envs._not_settotalmass]

    def record(msg):
        return logging.LogRecord("absl", logging.WARNING, "", 0, msg, None, None)

    assert not envs._not_settotalmass(record("The settotalmass attribute is deprecated"))
    assert envs._not_settotalmass(record("something else"))


def test_cheetah_makes_no_deprecation_noise():
    code = "import envs; envs.make('cheetah_run', obs='state', render=False)"
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "settotalmass" not in out.stderr


def test_close_frees_the_rendering_contexts():
    env = envs.make("cheetah_run", max_steps=3)
    env.reset()
    assert env.step(np.zeros(env.action_dim))["image"].shape == (64, 64, 3)
    assert env._env.physics._contexts  # the camera made them
    env.close()
    assert env._camera is None and not env._env.physics._contexts


def test_rows_in_replay_format_at_reset_and_after_each_step():
    env = envs.make("walker_walk", obs="state", render=False, max_steps=3)
    first = env.reset()
    keys = {"state", "reward", "dense_reward", "sparse_reward", "discount", "is_first",
            "is_last", "is_terminal"}
    assert set(first) == keys  # no image: a state run that renders nothing
    assert (first["reward"], first["dense_reward"], first["sparse_reward"]) == (0, 0, 0)
    assert first["discount"] == 1.0  # dm_control's first time step has none
    assert first["is_first"] is True and not first["is_last"] and not first["is_terminal"]
    rows = [env.step(np.zeros(env.action_dim)) for _ in range(3)]
    assert all(set(r) == keys for r in rows)
    assert [r["is_first"] for r in rows] == [False] * 3
    assert [r["is_last"] for r in rows] == [False, False, True]
    assert [r["is_terminal"] for r in rows] == [False] * 3
    assert [r["discount"] for r in rows] == [1.0] * 3


@pytest.mark.parametrize("sparse", [False, True])
def test_reward_is_the_dense_or_sparse_sum_of_the_simulator_steps(sparse):
    env = envs.make("walker_walk", obs="state", sparse=sparse, render=False, seed=0)
    env.reset()
    seen = _steps_seen(env)
    for t in range(5):
        row = env.step(np.zeros(env.action_dim))
        mine = [ts.reward for _, ts in seen[2 * t:2 * t + 2]]  # R = 2 simulator steps
        assert row["dense_reward"] == pytest.approx(sum(mine))
        assert row["sparse_reward"] == pytest.approx(envs.sparse_reward(mine))
        assert row["reward"] == (row["sparse_reward"] if sparse else row["dense_reward"])
    assert row["dense_reward"] > 0.1 and row["sparse_reward"] == 0  # the two kinds differ here


def test_a_real_termination_is_terminal_with_discount_zero():
    import dm_env
    env = envs.make("cheetah_run", obs="state", render=False)
    env.reset()
    seen = _steps_seen(env)
    step = env._env.step
    env._env.step = lambda a: step(a)._replace(step_type=dm_env.StepType.LAST, discount=0.0)
    row = env.step(np.zeros(env.action_dim))
    assert row["is_terminal"] is True and row["is_last"] is True and row["discount"] == 0.0
    assert env.action_repeat == 4 and len(seen) == 1  # the repeat stops at the episode's end


def test_dmcenv_defaults_are_makes():
    env, made = envs.DMCEnv("cheetah_run"), envs.make("cheetah_run", seed=0)
    assert (env.obs_kind, env.sparse, env.size) == ("pixels", False, 64)
    assert made.sparse is False and made.obs_kind == "pixels"
    a, b = env.reset(), made.reset()
    assert a["image"].shape == (64, 64, 3)
    np.testing.assert_array_equal(a["state"], b["state"])  # seed 0 by default


def test_a_chosen_action_repeat_sets_the_episode_length():
    assert envs.episode_steps("walker_walk") == 500 and envs.episode_steps("cheetah_run") == 250
    assert envs.episode_steps("walker_walk", 3) == 334  # the last agent step is cut short
    assert type(envs.episode_steps("walker_walk", 3)) is int
    assert envs.episode_steps("walker_walk", 4, max_steps=7) == 7
    env = envs.make("walker_walk", obs="state", render=False, action_repeat=4)
    assert env.action_repeat == 4 and env.max_steps == 250
    env.reset()
    seen = _steps_seen(env)
    env.step(np.zeros(env.action_dim))
    assert len(seen) == 4
    assert envs.make("walker_walk", obs="state", render=False, action_repeat=1).max_steps == 1000
    with pytest.raises(ValueError, match="action_repeat must be >= 1, got -1"):
        envs.make("walker_walk", obs="state", render=False, action_repeat=-1)


def test_bad_obs_kind_is_named():
    with pytest.raises(ValueError, match="obs must be 'pixels' or 'state', got 'rgb'"):
        envs.make("walker_walk", obs="rgb")


def test_camera_per_domain_unless_chosen():
    assert envs.make("quadruped_walk", obs="state", render=False).camera == 2
    assert envs.make("walker_walk", obs="state", render=False).camera == 0
    assert envs.make("quadruped_walk", obs="state", render=False, camera=1).camera == 1


def test_images_when_pixels_or_asked_for():
    kinds = {("pixels", True): True, ("pixels", False): True, ("state", True): True,
             ("state", False): False}
    for (obs, render), has_image in kinds.items():
        row = envs.make("cheetah_run", obs=obs, render=render, max_steps=2).reset()
        assert ("image" in row) == has_image, (obs, render)
    assert "image" in envs.make("cheetah_run", obs="state", max_steps=2).reset()  # render=True


def test_seed_zero_by_default_and_the_task_rng_restores_a_reset():
    a = envs.make("walker_walk", obs="state", render=False)
    b = envs.make("walker_walk", obs="state", render=False, seed=0)
    first = a.reset()["state"]
    np.testing.assert_array_equal(first, b.reset()["state"])
    saved = a.rng_state()
    second = a.reset()["state"]
    assert not np.array_equal(first, second)  # each reset draws a new initial state
    a.set_rng_state(saved)
    np.testing.assert_array_equal(a.reset()["state"], second)


def test_state_names_one_per_entry_of_the_flat_state():
    env = envs.make("walker_walk", obs="state", render=False)
    names = env.state_names()
    assert len(names) == env.state_dim == 24 and len(set(names)) == 24
    assert names[:2] == ["orientations[0]", "orientations[1]"] and "height" in names
    assert names.index("height") == env.state_index("height")


def test_headless_gl_only_where_the_user_chose_none(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    envs.use_headless_gl()
    assert os.environ["MUJOCO_GL"] == "egl"
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    envs.use_headless_gl()
    assert os.environ["MUJOCO_GL"] == "osmesa"
    monkeypatch.setenv("MUJOCO_GL", "")  # glfw to dm_control: a choice, not an absence
    envs.use_headless_gl()
    assert os.environ["MUJOCO_GL"] == ""
