"""Expert-like episodes for tests: random actions in a real environment, both observation kinds."""
import numpy as np

import envs
import replay


def record_random(task, out_dir, episodes=2, steps=20, seed=0):
    env = envs.make(task, obs="pixels", seed=seed, max_steps=steps)
    rng = np.random.default_rng(seed)
    for i in range(episodes):
        rows, actions = [env.reset()], []
        while not rows[-1]["is_last"]:
            actions.append(rng.uniform(-1, 1, env.action_dim).astype(np.float32))
            rows.append(env.step(actions[-1]))
        episode = replay.episode_from_rows(rows, actions, task, env.action_repeat)
        replay.save_episode(out_dir / f"{i:06d}.npz", episode)
    return out_dir
