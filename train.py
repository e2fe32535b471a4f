"""Train FENet: Algorithm 1 of the paper, block by block.

    python train.py --task walker_walk --sparse            # the paper's setting, from pixels
    python train.py --task walker_walk --obs state --tiny  # seconds on a CPU
    python train.py --resume runs/RUN_DIR                  # continue an interrupted run
    python plot.py runs/*                                  # learning curves

A run directory holds config.json, metrics.jsonl (every loss term by name, one line per episode
and per evaluation), tb/ (TensorBoard), episodes/ (D_A as .npz), videos/, checkpoint.pt and
LOCK: rundir.py writes and restores metrics.jsonl, tb/ and checkpoint.pt and holds LOCK (one
process per run); schedule.py says when a run evaluates and what is left.
"""
import argparse
import collections
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch

import config as config_lib
import demonstrations
import envs
import replay
import rundir
import schedule
from fenet import FENet, NonFiniteLoss
from runtime import (check_stop, counted, machine, resolve_device, stop_deferred,
                     stop_on_sigterm)


def obs_key(cfg):
    return "image" if cfg.obs == "pixels" else "state"


def observation_shape(env, key):
    """The shape of one observation the agent gets: (size, size, 3) images or (state_dim,)."""
    return (env.size, env.size, 3) if key == "image" else (env.state_dim,)


def make_env(cfg, seed, render=None):
    return envs.make(cfg.task, obs=cfg.obs, sparse=cfg.sparse, seed=seed,
                     action_repeat=cfg.action_repeat, fast_render=cfg.fast_render,
                     max_steps=cfg.max_episode_steps,
                     render=cfg.obs == "pixels" if render is None else render)


def run_episode(env, agent, explore, rng, frames=None, policy="posterior"):
    """One episode with `agent` (reset(), act(obs, explore, rng)), or uniform random actions if
    it is None; `policy` names one of agent.test_policies. Returns (episode dict in replay.py's
    format, return)."""
    kwargs = {} if policy == "posterior" else {"policy": policy}
    rows, actions = [env.reset()], []
    if agent is not None:
        agent.reset()
    key = "image" if env.obs_kind == "pixels" else "state"
    while not rows[-1]["is_last"]:
        if frames is not None:
            frames.append(rows[-1]["image"])
        if agent is None:
            a = rng.uniform(-1, 1, env.action_dim).astype(np.float32)
        else:
            a = agent.act(rows[-1][key], explore, rng, **kwargs)
        actions.append(a)
        rows.append(env.step(a))
        check_stop()  # a stop that torch.compile swallowed while the first action compiled
    episode = replay.episode_from_rows(rows, actions, env.task, env.action_repeat)
    return episode, float(episode["reward"].sum())


def dense_return(episode):
    """The environment's own return, also for --sparse runs (comparable across settings)."""
    return float(episode["dense_reward"].sum())


TEST_SAVE_EVERY_S = 60  # in an evaluation, a checkpoint at least this often (Run.evaluate)


def evaluate(cfg, agent, env, rng, video_path=None, done=None, after_episode=None):
    """E test episodes without exploration noise per policy of agent.test_policies (FENet: the
    posterior, then the prior's mean); mean and std of the return (paper: 10). Keys: test/return_*
    for the posterior, test/prior_return_* for the prior.
    done: {policy: [[return, dense return], ...]} of test episodes played before (an evaluation
    a stop cut short), which are not played again; it grows by each episode played, and
    after_episode(done) is called after each."""
    out, frames = {}, []
    done = {} if done is None else done
    for policy in agent.test_policies:
        played = done.setdefault(policy, [])
        for i in range(len(played), cfg.eval_episodes):
            want_video = (i == 0 and policy == "posterior" and video_path is not None
                          and env.render_images)
            episode, ret = run_episode(env, agent, False, rng, frames if want_video else None,
                                       policy)
            played.append([ret, dense_return(episode)])
            if after_episode:
                after_episode(done)
        returns, dense = ([x[k] for x in played[:cfg.eval_episodes]] for k in (0, 1))
        p = "test/" if policy == "posterior" else f"test/{policy}_"
        out.update({f"{p}return_mean": float(np.mean(returns)),
                    f"{p}return_std": float(np.std(returns)),
                    f"{p}dense_return_mean": float(np.mean(dense))})
    if frames:
        import imageio.v3 as iio
        video_path.parent.mkdir(parents=True, exist_ok=True)
        iio.imwrite(video_path, np.stack(frames), duration=40, loop=0)
    return out


def load_agent(run_dir, cls=config_lib.Config, agent_cls=FENet):
    """A finished or stopped run as its last checkpoint left it: (its config, an environment of
    its task seeded cfg.seed, the agent), for plot.py --beliefs and handover.py (FENet runs of
    train.py) and planning_gap.py (baselines.py passes its config and agent classes)."""
    run_dir = Path(run_dir)
    if not (run_dir / "checkpoint.pt").is_file():
        raise SystemExit(f"error: no {run_dir / 'checkpoint.pt'}; give the folder train.py made "
                         "for the run (a sweep's run holds it one level down: sweeps/NAME/RUN/*/)")
    saved = json.loads((run_dir / "config.json").read_text())
    baseline = "agent" in {f.name for f in dataclasses.fields(cls)}
    if "agent" in saved and not baseline:
        raise SystemExit(f"error: {run_dir} is a run of baselines.py's {saved['agent']}; this "
                         "reads FENet runs of train.py (q_psi and p_theta)")
    if baseline and "agent" not in saved:
        raise SystemExit(f"error: {run_dir} is a FENet run of train.py; this reads runs of "
                         "baselines.py")
    cfg = cls(**config_lib.saved_config(saved, cls))  # as --resume reads it
    env = make_env(cfg, cfg.seed)
    agent = agent_cls(cfg, observation_shape(env, obs_key(cfg)), env.action_dim)
    state = torch.load(run_dir / "checkpoint.pt", map_location=agent.device, weights_only=False)
    agent.load_state_dict(state["agent"])
    return cfg, env, agent


class EpisodeTerms:
    """The sums of one collected episode's update terms for its metrics row. They live in the
    checkpoint's counters ("update_partial"), so that a stop between an episode's updates and
    its end loses none of its row: the resumed run goes on from them."""

    def __init__(self, counters):
        self.counters = counters
        part = counters.get("update_partial", {"sums": {}, "updates": 0, "seconds": 0.0})
        self.sums = collections.defaultdict(float, part["sums"])
        self.updates, self.t0 = part["updates"], time.time() - part["seconds"]

    def add(self, metrics):
        """One update's terms (name -> float)."""
        for k, v in metrics.items():
            self.sums[k] += v
        self.updates += 1
        self.counters["update_partial"] = {"sums": dict(self.sums), "updates": self.updates,
                                           "seconds": time.time() - self.t0}

    def row(self):
        """The episode's mean terms and its update rate; it has ended, so the sums leave the
        counters."""
        self.counters.pop("update_partial", None)
        seconds = time.time() - self.t0  # its updates and its acting
        return {**{k: v / max(self.updates, 1) for k, v in self.sums.items()},
                "updates_per_s": self.updates / max(seconds, 1e-9), "time/collect_s": seconds}


class Run:
    """The state of one run: config, agent, environments, D_E, D_A, counters, logs, checkpoint."""

    def __init__(self, cfg, run_dir, agent_cls, datasets_of):
        self.cfg, self.run_dir, self.datasets_of = cfg, Path(run_dir), datasets_of
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.ckpt, self.episode_dir = self.run_dir / "checkpoint.pt", self.run_dir / "episodes"
        self.device = resolve_device(cfg.device)  # main() has checked it
        self.machine = machine(self.device)  # named in each timed row (progress.py reads it)
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        self.rng = rundir.seed_everything(cfg.seed)
        self.env = make_env(cfg, cfg.seed)
        self.test_env = make_env(cfg, cfg.seed + 10_000, render=cfg.obs == "pixels" or cfg.video)
        self.key = obs_key(cfg)
        self.obs_shape = observation_shape(self.env, self.key)
        self.agent = agent_cls(cfg, self.obs_shape, self.env.action_dim, self.device)
        self.rngs = {"numpy": self.rng, "env": self.env, "test_env": self.test_env}
        self.counters = {"episode": 0, "seed_episodes": 0, "update": 0, "c": 0, "env_steps": 0}
        files = sorted(self.episode_dir.glob("*.npz")) if self.episode_dir.is_dir() else []
        # episode files are numbered past every file there: a deleted one leaves a gap, and
        # no new episode ever overwrites an old one
        self.next_file = 1 + max((int(f.stem) for f in files if f.stem.isdigit()), default=-1)
        if self.ckpt.exists():  # --resume
            self.counters = rundir.load_checkpoint(self.ckpt, self.agent, self.rngs)
            self.resume_to(cfg.episodes)
        elif files:  # --resume of a run stopped in its seed episodes, before any checkpoint
            self.counters["seed_episodes"] = n = min(len(files), cfg.seed_episodes)
            self.counters["env_steps"] = self.env.action_repeat * sum(
                len(replay.load_episode(f, keys=("reward",))["reward"]) - 1 for f in files[:n])
        else:
            (self.run_dir / "config.json").write_text(json.dumps(dataclasses.asdict(cfg),
                                                                 indent=2))
        self.resumed = self.ckpt.exists() or bool(files)  # a run begun before this process
        if self.resumed:
            c = self.counters
            print(f"resumed {self.run_dir}: {c['seed_episodes']} of {cfg.seed_episodes} seed "
                  f"episodes, {c['episode']} collected episodes, {c['update']} updates",
                  file=sys.stderr)
        self.logger = rundir.Logger(self.run_dir)
        self.logger.drop_after(self.counters["env_steps"])  # rows of work about to be redone

    def resume_to(self, episodes):
        """A resumed run goes on to `episodes` collected episodes, at least those it has; its
        config.json says so from now on, so that a later --resume without --episodes goes on
        to the same end (written whole, then renamed: a crash leaves the old file)."""
        done = self.counters["episode"]
        if episodes < done:
            raise rundir.CheckpointError(
                f"--episodes {episodes}: {self.run_dir} has collected {done} episodes already; "
                f"give --episodes {done} or more to resume it")
        if episodes == done:
            print(f"{self.run_dir} has all its {done} episodes; give --episodes more than {done} "
                  "to go on", file=sys.stderr)
        path = self.run_dir / "config.json"
        saved = json.loads(path.read_text())
        if saved.get("episodes") != episodes:
            saved["episodes"] = episodes
            partial = path.with_suffix(".json.tmp")
            partial.write_text(json.dumps(saved, indent=2))
            partial.replace(path)

    def save(self):
        rundir.save_checkpoint(self.ckpt, self.agent, self.counters, self.rngs, self.cfg)

    def log(self, scalars):
        self.logger.write(self.counters["env_steps"], scalars)

    @property
    def uses_expert(self):
        return any("expert" in self.datasets_of(e) for e in (0, self.cfg.episodes - 1))

    def init_datasets(self):
        """D_E from the expert data (if the mode uses it); D_A from this run's episodes."""
        self.data_e = (demonstrations.expert_dataset(self.cfg, self.key, self.obs_shape,
                                                     self.env.action_repeat)
                       if self.uses_expert else None)
        stored = self.counters["seed_episodes"] + self.counters["episode"]
        self.data_a = replay.EpisodeDataset(self.episode_dir if stored else None,
                                            keys=(self.key, "action", "reward"), limit=stored)

    def fit_standardizer(self):
        """NOTES decision 17: states are standardised by the per-dimension mean and std of D_E
        when the run learns from it at all (what is to be imitated, and the same statistics for
        every mode on the same demonstrations), else of the S seed episodes of D_A. Fixed from
        then on; a resumed run keeps the values from its checkpoint."""
        if self.cfg.obs != "state" or not self.cfg.standardize or self.counters["update"] > 0:
            return
        data = [self.data_e] if self.data_e is not None else [self.data_a]
        self.agent.fit_standardizer(*replay.moments(data, self.key))

    def add_episode(self, episode):
        self.data_a.add(episode, self.episode_dir / f"{self.next_file:06d}.npz")
        self.next_file += 1
        self.counters["env_steps"] += (len(episode["action"]) - 1) * self.env.action_repeat

    def draw(self, data, datasets, name):
        """B chunks of L rows from D_E or D_A, as tensors, if this phase trains on it."""
        if name not in datasets:
            return None
        before = self.cfg.burn_in if self.cfg.episode_starts else 0  # NOTES decision 19
        chunks = data.sample(self.cfg.batch_size, self.cfg.chunk_length, self.rng, before,
                             self.cfg.start_chunk_weight)
        return self.agent.batch_to_torch(chunks, self.key)

    def draw_beliefs(self, episode):
        """beliefs.py on the first L rows of episodes of D_E and D_A, for agents with an RSSM:
        a PNG for state runs (one D_E episode, or D_A's without expert data); for pixel runs a
        GIF of two chunks of each side by side and a PNG of the first one's actions. Files
        beliefs/episode_N.*. Draws on its own generators: the run's random streams stay."""
        if not hasattr(self.agent.nets, "rssm"):
            return
        import beliefs
        rng = np.random.default_rng(episode)
        sources = [d for d in (self.data_e, self.data_a) if d is not None and len(d)]
        picks = [(d, int(i)) for d in sources for i in rng.integers(len(d), size=2)]
        if self.key == "state":
            picks = picks[:1]
        drawn = []
        for data, i in picks:
            with rundir.kept_global_rngs():
                drawn.append(beliefs.believe_episode(self.agent, data.episode(i),
                                                     self.cfg.chunk_length, self.key))
            if not isinstance(self.agent, FENet):  # PlaNet's policy heads are never trained
                drawn[-1].update(prior_action=None, posterior_action=None)
        out = self.run_dir / "beliefs" / f"episode_{episode:05d}"
        out.parent.mkdir(parents=True, exist_ok=True)
        if self.key == "state":
            beliefs.plot_state_beliefs(drawn[0], self.env.state_names(), out.with_suffix(".png"))
            return
        import imageio.v3 as iio
        iio.imwrite(out.with_suffix(".gif"), beliefs.belief_frames(drawn), duration=80, loop=0)
        beliefs.plot_actions(drawn[0], f"{out}_actions.png")

    def has_evaluation(self, episode):
        """Whether metrics.jsonl holds the test row of this collected episode (a stop can cut
        an evaluation short after the episode's counters moved on)."""
        path = self.run_dir / "metrics.jsonl"
        if not path.exists():
            return False
        rows = (json.loads(x) for x in path.read_text().splitlines() if x.strip())
        return any("test/return_mean" in r and r.get("episode") == episode for r in rows)

    def evaluate(self, bar):
        """The test episodes after this collected episode. Each one played is kept in the
        counters (`test_partial`; saved every TEST_SAVE_EVERY_S and at a stop), so a stop in a
        long evaluation (PlaNet's ten: half an hour on a CPU) loses one test episode at most:
        resumed, the evaluation plays only the test episodes it lacks."""
        episode, t0 = self.counters["episode"], time.time()
        partial = self.counters.get("test_partial")
        if not partial or partial["episode"] != episode:
            partial = {"episode": episode, "done": {}, "seconds": 0.0}
        self.counters["test_partial"] = partial  # evaluate() fills partial["done"] in place
        before, last_save = partial["seconds"], time.time()

        def keep(_done):  # after each test episode
            nonlocal last_save
            partial["seconds"] = before + time.time() - t0
            if time.time() - last_save >= TEST_SAVE_EVERY_S:
                self.save()
                last_save = time.time()
        video = (self.run_dir / "videos" / f"episode_{episode:05d}.gif" if self.cfg.video
                 else None)
        test = evaluate(self.cfg, self.agent, self.test_env, self.rng, video, partial["done"],
                        keep)
        self.counters.pop("test_partial", None)
        self.log({**test, "episode": episode, "time/test_s": before + time.time() - t0,
                  "machine": self.machine, "threads": torch.get_num_threads()})
        if self.cfg.video:
            self.draw_beliefs(episode)
        prior = ("" if "test/prior_return_mean" not in test else
                 f"; policy prior {test['test/prior_return_mean']:.1f} +- "
                 f"{test['test/prior_return_std']:.1f}")
        bar.write(f"  test return {test['test/return_mean']:.1f} +- "
                  f"{test['test/return_std']:.1f} over {counted(self.cfg.eval_episodes, 'episode')}"
                  f"{prior}")


def train(cfg, run_dir, agent_cls=FENet, datasets_of=None, progress=True):
    """Algorithm 1. `agent_cls` and `datasets_of(episode) -> {'expert', 'agent'}` let the
    baselines reuse this loop; FENet's datasets follow its training mode."""
    from tqdm import tqdm
    datasets_of = datasets_of or (
        lambda ep: config_lib.phase_of(cfg.mode, ep, cfg.pretrain_episodes))
    run = Run(cfg, run_dir, agent_cls, datasets_of)
    n, agent = run.counters, run.agent
    try:
        if run.uses_expert:
            # a missing or mismatched expert is said before any timing
            demonstrations.check_source(cfg, run.key, run.obs_shape, run.env.action_repeat)
        schedule.estimate_cost(run)  # before the expensive work below, so a user can stop in time
        # Algorithm 1: "Initialize expert dataset D_E with N expert trajectories" and D_A
        run.init_datasets()
    except KeyboardInterrupt:  # timing or recording demonstrations: nothing of the run to save
        recording = run.uses_expert and not cfg.expert_dir
        print("\ninterrupted before the seed episodes; "
              + (f"continue with `python {Path(sys.argv[0]).name} --resume {run.run_dir}`"
                 if run.resumed else "the run had not begun, so its folder is removed")
              + ("; the demonstrations recorded so far stay cached, and the next run goes on "
                 "from them" if recording else ""), file=sys.stderr)
        raise
    bar = tqdm(total=cfg.seed_episodes, initial=n["seed_episodes"], unit="episode",
               disable=not progress, dynamic_ncols=True, desc="seed episodes")
    try:
        # Algorithm 1: "Initialize agent dataset D_A with S random episodes"
        while n["seed_episodes"] < cfg.seed_episodes:
            episode, ret = run_episode(run.env, None, True, run.rng)
            run.add_episode(episode)
            n["seed_episodes"] += 1
            run.log({"seed/return": ret})
            bar.update(1)
        run.fit_standardizer()  # states only, not in Algorithm 1 (pixels have a fixed scale)
        run.save()
        bar.close()
        bar = tqdm(total=cfg.episodes * cfg.collect_interval, initial=n["update"], unit="update",
                   disable=not progress, dynamic_ncols=True, desc=getattr(cfg, "agent", "FENet"))
        if (n["episode"] and schedule.evaluation_due(cfg, n["episode"])
                and not run.has_evaluation(n["episode"])):
            run.evaluate(bar)  # the evaluation that a stop cut short, before going on
        while n["episode"] < cfg.episodes:  # Algorithm 1: "while not converged"
            datasets = datasets_of(n["episode"])
            terms = EpisodeTerms(n)  # this episode's update terms so far (a resumed run's too)
            while n["c"] < cfg.collect_interval:  # "for update step c = 1..C"
                with stop_deferred():  # a stop waits for the step to be taken and counted
                    # "Draw expert data ~ D_E" (IL) and "Draw agent data ~ D_A" (RL): B chunks
                    expert = run.draw(run.data_e, datasets, "expert")
                    own = run.draw(run.data_a, datasets, "agent")
                    # "Compute F_IL (fil), F_RL (frl), L (value_loss)"; "Update parameters"
                    # theta, phi, psi, omega by Adam, omega_targ toward omega (fenet.Agent.update)
                    terms.add(agent.update(expert, own, datasets))
                    n["c"], n["update"] = n["c"] + 1, n["update"] + 1
                bar.update(1)
                check_stop()
            # Algorithm 1, "Environment interaction": u_t <- q_phi(u_t|h_t, o_t), a_t <- q_psi,
            # "Add exploration noise to actions", r_t, o_{t+1} <- env.step(a_t), t = 1..T
            t_act = time.time()
            episode, ret = run_episode(run.env, agent, True, run.rng)
            run.add_episode(episode)  # "D_A <- D_A u {(o_t, a_t, r_t, o_t+1)}"
            n["episode"], n["c"] = n["episode"] + 1, 0
            line = terms.row()  # the mean of each term, updates_per_s, time/collect_s
            line.update({"train/return": ret, "train/dense_return": dense_return(episode),
                         "episode": n["episode"], "update": n["update"],
                         "time/act_s": time.time() - t_act,
                         "machine": run.machine, "threads": torch.get_num_threads(),
                         **agent.episode_scalars()})
            run.log(line)
            bar.set_postfix(episode=n["episode"], ret=f"{ret:.1f}")
            bar.write(summary_line(n, ret, line))
            if schedule.evaluation_due(cfg, n["episode"]):
                run.evaluate(bar)
            if schedule.Every(cfg.checkpoint_every)(n["episode"]):
                run.save()
        run.save()
    except KeyboardInterrupt:
        bar.close()  # before the message, or closing it later reprints the bar below it
        run.save()
        print(f"\ninterrupted: checkpoint saved; continue with `python "
              f"{Path(sys.argv[0]).name} --resume {run.run_dir}`", file=sys.stderr)
        raise
    except NonFiniteLoss as e:
        run.save()  # the parameters are those before the bad step
        raise NonFiniteLoss(f"{e} at update {n['update']}; the checkpoint in {run.run_dir} "
                            "holds the parameters before this step") from e
    except Exception:
        bar.close()
        run.save()  # a crash keeps what was learned; --resume continues from here
        print(f"crashed: checkpoint saved in {run.run_dir}", file=sys.stderr)
        raise
    finally:
        bar.close()
        run.logger.close()
        run.env.close()
        run.test_env.close()
    return n


def summary_line(counters, ret, line):
    keys = [k for k in ("expert/F_IL", "agent/F_RL", "agent/L", "loss") if k in line]
    losses = " ".join(f"{k.split('/')[-1]}={line[k]:.4g}" for k in keys)
    return f"episode {counters['episode']} steps {counters['env_steps']} return {ret:.1f} {losses}"


def parse(argv, cls=config_lib.Config, description=__doc__):
    p = argparse.ArgumentParser(description=description,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    config_lib.add_arguments(p, cls)
    p.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue the run in RUN_DIR with its saved config (--episodes, "
                        "--device and --threads may be changed; --episodes is saved for the "
                        "next --resume)")
    args = p.parse_args(argv)
    if args.resume:
        run_dir = Path(args.resume)
        if not (run_dir / "config.json").exists():
            p.error(f"--resume {run_dir}: no config.json there; give a run directory that "
                    "train.py created")
        saved = json.loads((run_dir / "config.json").read_text())
        if "agent" in saved and "agent" not in {f.name for f in dataclasses.fields(cls)}:
            p.error(f"--resume {run_dir}: a baselines.py run (--agent {saved['agent']}); resume "
                    f"it with `python baselines.py --resume {run_dir}`")
        if "agent" not in saved:
            cls = config_lib.Config  # a FENet run, also when baselines.py is asked to resume it
        ignored = sorted(config_lib.given_flags(p, argv) - {"resume", *config_lib.RESUME_CHANGES})
        if ignored:
            *rest, last = map(config_lib.flag, config_lib.RESUME_CHANGES)
            print(f"warning: --resume keeps the run's saved config; ignoring "
                  f"{', '.join(map(config_lib.flag, ignored))} (only "
                  f"{', '.join(rest)} and {last} change on resume)", file=sys.stderr)
        for name in config_lib.RESUME_CHANGES:
            if getattr(args, name) != p.get_default(name):
                saved[name] = getattr(args, name)
        known = {f.name for f in dataclasses.fields(cls)}  # all "given": --tiny overrides none
        return cls(**config_lib.saved_config(saved, cls)), run_dir, p, known
    return (config_lib.from_args(args, cls), None, p,
            config_lib.given_flags(p, argv))  # flags the --tiny preset must not override


def main(argv=None, cls=config_lib.Config, agent_cls=FENet, datasets_of=None,
         description=__doc__):
    """The command line of train.py; baselines.py passes its config, agent and datasets."""
    envs.use_headless_gl()
    stop_on_sigterm()
    cfg, run_dir, parser, given = parse(argv, cls, description)
    if type(cfg) is not cls:  # baselines.py --resume of a FENet run
        agent_cls, datasets_of = FENet, None
    try:
        cfg = cfg.resolved(given)  # a resumed config was resolved when saved: all "given"
        resolve_device(cfg.device)
    except ValueError as e:
        parser.error(str(e))
    fresh = run_dir is None
    unread = [config_lib.flag(name) for name in cfg.unread() if name in given]
    if fresh and unread:  # (on --resume, parse warns of every flag it ignores)
        them = "it" if len(unread) == 1 else "them"
        print(f"warning: {cfg.learner()} does not use {', '.join(unread)}; ignoring {them}",
              file=sys.stderr)
    try:
        run_dir = run_dir or rundir.new_run_dir(cfg.logdir, rundir.run_name(cfg))
    except OSError as e:  # a parent that is a file, or not writable, or on a read-only disk
        parser.error(f"--logdir {cfg.logdir}: cannot make a run directory there "
                     f"({e.strerror or e}); give a writable folder")
    print(f"run directory: {run_dir}", file=sys.stderr)

    def remove_if_never_begun():  # a run that never started leaves no folder behind
        if fresh and run_dir.is_dir() and {p.name for p in run_dir.iterdir()} <= {"config.json",
                                                                                  "LOCK"}:
            shutil.rmtree(run_dir)
    try:
        with rundir.hold(run_dir):  # one process per run
            train(cfg, run_dir, agent_cls, datasets_of and datasets_of(cfg))
    except KeyboardInterrupt:
        remove_if_never_begun()
        sys.exit(130)
    except (NonFiniteLoss, FileNotFoundError, replay.EpisodeError, rundir.CheckpointError,
            envs.SetupError) as e:
        remove_if_never_begun()
        sys.exit(f"error: {e}")
    return run_dir


if __name__ == "__main__":
    main()
