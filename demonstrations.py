"""D_E, the expert demonstrations a run learns from (Algorithm 1: "Initialize D_E with N expert
trajectories"): the episodes of --expert-dir, or those experts.py records on first use and
caches, checked against the run's task, action repeat and observations.
"""
import sys
from pathlib import Path

import replay
import rundir


def check_source(cfg, key=None, obs_shape=None, action_repeat=None):
    """Raise now, before a run times or records anything, the error expert_dataset would raise
    for a missing source: no episodes in --expert-dir, or no cached episodes enough and no
    shipped policy to record them with; given the run's observation `key`, also episodes of
    another task, action repeat or observation shape (check_origin) where they exist already."""
    path = None
    if cfg.expert_dir:
        path = Path(cfg.expert_dir)
        if not path.is_dir() or not any(path.glob("*.npz")):
            raise FileNotFoundError(
                f"--expert-dir {path}: "
                f"{'no such directory' if not path.is_dir() else 'no .npz episodes there'}. "
                f"Record some with `python experts.py record --task {cfg.task} --expert "
                f"{cfg.expert} --episodes {cfg.expert_episodes} --out {path}`")
    else:
        import experts
        if experts.missing_demonstrations(cfg.task, cfg.expert, cfg.expert_episodes,
                                          max_steps=cfg.max_episode_steps):
            with rundir.kept_global_rngs():  # building the actor draws its initial weights
                experts.load_policy(cfg.task, cfg.expert)  # MissingPolicyError: the command
        else:
            path = experts.default_data_dir(cfg.task, cfg.expert, cfg.max_episode_steps)
    if key is not None and path is not None:
        first = replay.load_episode(sorted(path.glob("*.npz"))[0])
        check_origin(path, first, cfg.task, action_repeat, key, obs_shape, warn=False)


def expert_dataset(cfg, key, obs_shape=None, action_repeat=None):
    """D_E: N expert episodes, from --expert-dir or recorded on first use and cached. Episodes
    of another task, action repeat or observation shape than the run's are an error."""
    check_source(cfg)
    if cfg.expert_dir:
        path = Path(cfg.expert_dir)
    else:
        import experts
        with rundir.kept_global_rngs():  # recording or not, the run's random streams are the same
            path = experts.ensure_demonstrations(cfg.task, cfg.expert, cfg.expert_episodes,
                                                 max_steps=cfg.max_episode_steps)
    first = replay.load_episode(sorted(path.glob("*.npz"))[0])
    check_origin(path, first, cfg.task, action_repeat, key, obs_shape)
    aliases = {}
    if cfg.sparse and "sparse_reward" in first:
        aliases = {"reward": "sparse_reward"}  # recorded by experts.py alongside dense rewards
    elif cfg.sparse:
        print(f"warning: {path} has no sparse_reward key; its rewards stay dense (F_IL does not "
              "use them; planet_demos does)", file=sys.stderr)
    data = replay.EpisodeDataset(path, keys=(key, "action", "reward"), limit=cfg.expert_episodes,
                                 aliases=aliases)
    data.episode(0)  # fail now, naming the file, if the observation kind is missing
    if len(data) < cfg.expert_episodes:
        print(f"warning: {path} holds {len(data)} expert episodes, fewer than N="
              f"{cfg.expert_episodes}; using them all", file=sys.stderr)
    return data


def check_origin(path, episode, task, action_repeat, key, obs_shape, warn=True):
    """Raise replay.EpisodeError if the expert episodes in `path` (`episode` is one of them)
    come from another task or action repeat, or have other observations, than the run.
    warn: say so where the episodes do not record their origin."""
    origin, fix = replay.meta(episode), (f"give --expert-dir a folder of {task} episodes, or "
                                         "leave it out to record them")
    if "task" not in origin:
        if warn:
            print(f"warning: {path}: the episodes do not record their task and action repeat; "
                  f"taking them for {task}", file=sys.stderr)
    elif origin["task"] != task or (action_repeat and origin.get("action_repeat", action_repeat)
                                    != action_repeat):
        raise replay.EpisodeError(
            f"{path}: expert episodes of {origin['task']} (action repeat "
            f"{origin.get('action_repeat', '?')}), but this run is {task} (action repeat "
            f"{action_repeat}); {fix}")
    if key in episode and obs_shape is not None and episode[key].shape[1:] != tuple(obs_shape):
        raise replay.EpisodeError(
            f"{path}: expert {key!r} observations of shape {episode[key].shape[1:]}, but this "
            f"run's {task} gives {tuple(obs_shape)}; {fix}")
