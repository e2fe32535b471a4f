"""DeepMind Control Suite environments as the paper uses them (Sec. 4, "Control tasks").

Each agent step repeats the action R times (cheetah R=4, walker and quadruped R=2), an episode is
1000 simulator steps (250 agent steps for cheetah, 500 for the others) from a random initial state,
actions lie in [-1, 1], and every step returns *both* observation kinds:

    image   uint8   (64, 64, 3)   rendered directly at that size
    state   float32 (D,)          the task's proprioceptive observations, flattened in key order

Sparse rewards (Sec. 4.2, "agents do not get rewards less than 0.5 per time step"): each
*simulator* step's reward below 0.5 becomes 0, then the rewards are summed over the action repeat.

Headless rendering needs MUJOCO_GL=egl before dm_control is imported. A library module must not
change the environment at import, so entry points call `use_headless_gl()` first; dm_control itself
is imported lazily, inside `make()`.
"""
import logging
import os

import numpy as np

# Paper Sec. 4: R=4 cheetah, R=2 walker and quadruped. Other domains: PlaNet's table (Hafner et al.
# 2019, Table 1), and 2 for a domain neither paper lists.
ACTION_REPEAT = {"cheetah": 4, "walker": 2, "quadruped": 2, "cartpole": 8, "reacher": 4,
                 "finger": 2, "ball_in_cup": 4}
DEFAULT_ACTION_REPEAT = 2
CAMERA = {"quadruped": 2}  # Dreamer's quadruped camera; camera 0 otherwise.
SIM_STEPS = 1000  # simulator steps per episode (paper Sec. 4)
SPARSE_THRESHOLD = 0.5  # Sec. 4.2

HEADLESS_HELP = ("MuJoCo could not render offscreen. Headless rendering uses EGL: set "
                 "MUJOCO_GL=egl before starting Python and, on a bare Debian/Ubuntu, install it "
                 "with `apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0`.")


class SetupError(RuntimeError):
    """dm_control cannot be imported or cannot render; the message says how to fix it."""


def use_headless_gl():
    """Set MUJOCO_GL=egl unless the user chose a backend. Call before dm_control is imported."""
    os.environ.setdefault("MUJOCO_GL", "egl")


def _render_error(e):
    """HEADLESS_HELP with the user's MUJOCO_GL and the error. An empty MUJOCO_GL is a choice,
    not an absence: dm_control (and mujoco) read it as glfw, which needs a display."""
    gl = os.environ.get("MUJOCO_GL")
    empty = "; dm_control reads an empty MUJOCO_GL as glfw: unset it or set it to egl"
    return SetupError(f"{HEADLESS_HELP} (MUJOCO_GL={gl!r}{empty if gl == '' else ''}; "
                      f"error: {e})")


def _suite():
    """dm_control.suite, imported on first use; a bad MUJOCO_GL gets the rendering advice."""
    try:
        from dm_control import suite
    except ModuleNotFoundError as e:  # a package missing is not a rendering problem
        raise SetupError(f"Python package {e.name!r} is not installed (needed by dm_control); "
                           "run `pip install -r requirements.txt`") from e
    except (ImportError, RuntimeError) as e:
        raise _render_error(e) from e
    absl = logging.getLogger("absl")
    if _not_settotalmass not in absl.filters:
        absl.addFilter(_not_settotalmass)
    return suite


def _not_settotalmass(record):
    """cheetah's model file uses a compiler attribute that MuJoCo calls deprecated, once per
    environment made: a warning about dm_control's files, not about this project's."""
    return "settotalmass" not in record.getMessage()


def all_tasks():
    """Every DeepMind Control Suite task as 'domain_task', e.g. 'walker_walk'."""
    suite = _suite()
    return sorted(f"{d}_{t}" for d, t in suite.ALL_TASKS)


def split_task(task):
    """'ball_in_cup_catch' -> ('ball_in_cup', 'catch'); raises ValueError naming the valid tasks."""
    suite = _suite()
    for domain, name in suite.ALL_TASKS:
        if f"{domain}_{name}" == task:
            return domain, name
    raise ValueError(f"unknown task {task!r}; valid tasks are: {', '.join(all_tasks())}")


def default_action_repeat(task):
    return ACTION_REPEAT.get(split_task(task)[0], DEFAULT_ACTION_REPEAT)


def episode_steps(task, action_repeat=None, max_steps=None):
    """Agent steps of one episode: SIM_STEPS simulator steps over the action repeat (the task's
    default where None); `max_steps` (agent steps) shortens it for tiny runs."""
    steps = -(-SIM_STEPS // (action_repeat or default_action_repeat(task)))
    return steps if max_steps is None else min(steps, max_steps)


def sparse_reward(sim_rewards, threshold=SPARSE_THRESHOLD):
    """Sec. 4.2: zero each simulator step's reward below `threshold`, then sum over the repeat."""
    r = np.asarray(sim_rewards, dtype=np.float64)
    return float(np.where(r < threshold, 0.0, r).sum())


class DMCEnv:
    """One dm_control task with action repeat, sparse rewards and fast 64x64 rendering.

    `reset()` and `step(a)` return one row of an episode (see replay.py for the time indexing):
    {"image", "state", "reward", "discount", "is_first", "is_last", "is_terminal"}.
    `reward` is what the agent learns from (sparse if asked); `dense_reward` and `sparse_reward`
    are always both there, so recorded data keeps both (the sparse sum cannot be derived from the
    dense sum over the action repeat afterwards).
    """

    def __init__(self, task, obs="pixels", sparse=False, seed=0, action_repeat=None, size=64,
                 camera=None, render=True, fast_render=True, max_steps=None):
        if obs not in ("pixels", "state"):
            raise ValueError(f"obs must be 'pixels' or 'state', got {obs!r}")
        domain, name = split_task(task)
        suite = _suite()
        self.task, self.obs_kind, self.sparse = task, obs, sparse
        self.action_repeat = action_repeat or default_action_repeat(task)
        if self.action_repeat < 1:
            raise ValueError(f"action_repeat must be >= 1, got {self.action_repeat}")
        self.size = size
        self.camera = CAMERA.get(domain, 0) if camera is None else camera
        self.render_images = render or obs == "pixels"
        self._env = suite.load(domain, name, task_kwargs={"random": seed})
        spec = self._env.action_spec()
        # The agent acts in [-1, 1]; a domain with other bounds (quadruped: [-1, 1.1], [-.8, .8])
        # gets the affine map of [-1, 1] onto its bounds.
        self._low, self._high = spec.minimum.astype(np.float64), spec.maximum.astype(np.float64)
        self.action_dim = spec.shape[0]
        self.state_dim = sum(int(np.prod(v.shape)) for v in self._env.observation_spec().values())
        self.max_steps = episode_steps(task, self.action_repeat, max_steps)
        self._camera = None
        if fast_render:  # ~8x faster at 64x64, images differ by ~1/255 on average
            self._env.physics.model.vis.quality.shadowsize = 0
            self._env.physics.model.vis.quality.offsamples = 0
        self._t = 0

    def _to_bounds(self, action):
        """[-1, 1] (out-of-range values clipped, as documented) onto the actuators' bounds."""
        action = np.clip(action, -1.0, 1.0)
        return self._low + (action + 1.0) * 0.5 * (self._high - self._low)

    @property
    def physics(self):
        return self._env.physics

    def simulate(self, physics_state, actions):
        """Open loop from a saved `physics.get_state()`: apply each agent action (A,) for R
        simulator steps, as step() does, without rewards or the time limit; returns the physics.
        The episode in progress cannot go on afterwards (its physics state is overwritten)."""
        physics = self._env.physics
        with physics.reset_context():  # recomputes what depends on the state, as a reset does
            physics.set_state(physics_state)
        for action in actions:
            physics.set_control(self._to_bounds(np.asarray(action, np.float64)))
            for _ in range(self.action_repeat):
                physics.step(self._env._n_sub_steps)  # one simulator (control) step
        return physics

    def state_names(self):
        """A name per entry of the flat state vector, from the task's observation spec:
        'height', 'orientations[3]', ..."""
        names = []
        for k, v in self._env.observation_spec().items():
            size = int(np.prod(v.shape))
            names += [k] if size == 1 else [f"{k}[{i}]" for i in range(size)]
        return names

    def state_index(self, key):
        """Position of the scalar observation `key` (e.g. 'torso_upright') in the flat state."""
        start = 0
        for k, v in self._env.observation_spec().items():
            size = int(np.prod(v.shape))
            if k == key:
                if size != 1:
                    raise ValueError(f"observation {key!r} has {size} values, not one")
                return start
            start += size
        raise ValueError(f"{key!r} is not an observation of this task; it has "
                         f"{list(self._env.observation_spec())}")

    def rng_state(self):
        """The task's random state (initial states), saved in checkpoints for exact resume."""
        return self._env.task.random.get_state()

    def set_rng_state(self, state):
        self._env.task.random.set_state(state)

    # -- observations --------------------------------------------------------------------------
    def close(self):
        """Free the rendering contexts now, while the interpreter is whole: left to garbage
        collection at exit (after Ctrl-C or SIGTERM, say), dm_control's MjrContext finaliser
        can fail noisily on half-torn-down modules. The environment is unusable afterwards."""
        self._camera = None
        self._env.physics.free()

    def render(self):
        """uint8 (size, size, 3) from one reused camera."""
        if self._camera is None:
            from dm_control.mujoco import engine
            try:
                self._camera = engine.Camera(self._env.physics, self.size, self.size, self.camera)
            except Exception as e:  # noqa: BLE001 - any GL failure gets the same advice
                raise _render_error(e) from e
        return self._camera.render().copy()

    def _row(self, ts, reward, dense, sparse, first):
        row = {"state": np.concatenate([np.asarray(v, np.float32).ravel()
                                        for v in ts.observation.values()]),
               "reward": np.float32(reward), "dense_reward": np.float32(dense),
               "sparse_reward": np.float32(sparse),
               "discount": np.float32(1.0 if ts.discount is None else ts.discount),
               "is_first": first, "is_last": False, "is_terminal": False}
        if self.render_images:
            row["image"] = self.render()
        return row

    def reset(self):
        self._t = 0
        return self._row(self._env.reset(), 0.0, 0.0, 0.0, True)

    def step(self, action):
        """Apply `action` (shape (A,), values clipped to [-1, 1]) for R simulator steps."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.action_dim,):
            raise ValueError(f"{self.task}: action shape {action.shape}, expected "
                             f"({self.action_dim},)")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"{self.task}: action is not finite: {action}")
        action = self._to_bounds(action)
        sim_rewards = []
        for _ in range(self.action_repeat):
            ts = self._env.step(action)
            sim_rewards.append(ts.reward or 0.0)
            if ts.last():
                break
        self._t += 1
        dense, sparse = float(np.sum(sim_rewards)), sparse_reward(sim_rewards)
        row = self._row(ts, sparse if self.sparse else dense, dense, sparse, False)
        terminal = ts.last() and ts.discount == 0.0  # a real termination, not the time limit
        row["is_terminal"] = bool(terminal)
        row["is_last"] = bool(ts.last() or self._t >= self.max_steps)
        return row


def make(task, obs="pixels", sparse=False, seed=0, action_repeat=None, size=64, **kwargs):
    """Paper-default environment for any 'domain_task' name (see DMCEnv for the keywords)."""
    return DMCEnv(task, obs=obs, sparse=sparse, seed=seed, action_repeat=action_repeat,
                  size=size, **kwargs)
