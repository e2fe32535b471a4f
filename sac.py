"""Soft Actor-Critic (Haarnoja et al. 2018) from proprioceptive states: the experts of
experts.py. Twin Q critics, a tanh-Gaussian actor, automatic temperature, a replay buffer,
acting at FENet's action repeat; training is resumable and keeps an actor snapshot with its
measured test return at every evaluation (experts.py export picks and ships them)."""
import copy
import csv
import json
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

import envs
import rundir
from config import DEVICES, check_fields, doc
from runtime import check_stop, resolve_device, stop_deferred

ROOT = Path(__file__).resolve().parent
POLICY_DIR = ROOT / "experts"  # shipped actors (experts.py) and SAC's small progress files


class AlreadyTrained(ValueError):
    """`experts.py train` has nothing to do; the message says what exists and how to go on."""


@dataclass
class SACConfig:
    """SAC hyperparameters (SAC paper, Table 1, and CleanRL's sac_continuous_action)."""
    steps: int = doc("agent steps of training (at the task's action repeat)", default=500_000)
    start_steps: int = doc("agent steps of uniform random actions before learning",
                           default=5_000)
    batch: int = doc("transitions per update", default=256)
    hidden: int = doc("units of each of the two hidden layers of actor and critics",
                      default=256)
    lr: float = doc("Adam's learning rate of actor, critics and temperature", default=3e-4)
    gamma: float = doc("discount", default=0.99)
    tau: float = doc("Polyak rate of the target critics", default=0.005)
    buffer: int = doc("replay buffer size, transitions", default=1_000_000)
    eval_every: int = doc("agent steps between evaluations (each keeps an actor snapshot)",
                          default=10_000)
    eval_episodes: int = doc("test episodes per evaluation", default=5)
    checkpoint_every: int = doc("agent steps between checkpoints", default=20_000)
    seed: int = doc("seed of the networks, the buffer's draws and the environment", default=0)
    device: str = doc("'auto' (cuda when available), 'cpu' or 'cuda'", default="auto")
    target_entropy_scale: float = doc("target entropy = -scale * |A| (SAC paper: scale 1)",
                                      default=1.0)
    upright_shaping: float = doc("c of the potential c * torso_upright (shaped_reward); 0: off",
                                 default=0.0)
    objective: str = doc("'task': the task's reward; 'getup': torso_upright (getup_reward)",
                         default="task")
    episode_steps: int = doc("agent steps per training/test episode; 0: the task's 500/250",
                             default=0)

    def check(self):
        """ValueError naming the flag, for a value SAC cannot train with (sac.train calls it
        before it makes any folder): e.g. --eval-every 0 used to stop the first step with a
        ZeroDivisionError, --batch 0 or --hidden 0 trained on regardless."""
        check_fields(self, choices={"device": DEVICES, "objective": ("task", "getup")},
                     at_least_one=("steps", "batch", "hidden", "buffer", "eval_every",
                                   "eval_episodes", "checkpoint_every"),
                     ranges=SAC_RANGES)


# SACConfig.check's ranges beyond ">= 1": (field, test, what the message says it must be).
SAC_RANGES = (
    ("start_steps", lambda x: x >= 0, ">= 0"),
    ("lr", lambda x: x > 0, "> 0"),
    ("gamma", lambda x: 0 <= x <= 1, "in [0, 1]"),
    ("tau", lambda x: 0 < x <= 1, "in (0, 1] (the target critics' Polyak rate)"),
    ("upright_shaping", lambda x: x >= 0, ">= 0 (0: off)"),
    ("episode_steps", lambda x: x >= 0, ">= 0 (0: the task's own length)"),
)


def mlp(inp, out, hidden):
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, out))


class Actor(nn.Module):
    """tanh-Gaussian policy pi(a|s): a = tanh(mu + sigma * eps)."""

    def __init__(self, state_dim, action_dim, hidden=256):
        super().__init__()
        self.net = mlp(state_dim, 2 * action_dim, hidden)
        self.dims = (state_dim, action_dim, hidden)

    def forward(self, s, deterministic=False):
        mu, log_std = self.net(s).chunk(2, -1)
        log_std = log_std.clamp(-5.0, 2.0)
        if deterministic:
            return torch.tanh(mu), None
        x = mu + log_std.exp() * torch.randn_like(mu)
        a = torch.tanh(x)
        logp = (-0.5 * ((x - mu) / log_std.exp()) ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(-1)
        logp = logp - (2 * (np.log(2) - x - F.softplus(-2 * x))).sum(-1)  # tanh correction
        return a, logp

    def reset(self):
        """Start of an episode (an Actor is stateless; Righted is not)."""

    @torch.no_grad()
    def act(self, state, deterministic=True):
        device = next(self.parameters()).device
        a, _ = self(torch.as_tensor(state, dtype=torch.float32, device=device)[None],
                    deterministic)
        return a[0].cpu().numpy()


class SAC:
    def __init__(self, state_dim, action_dim, cfg, device="cpu"):
        self.cfg, self.device = cfg, torch.device(device)
        self.actor = Actor(state_dim, action_dim, cfg.hidden).to(self.device)
        self.q1, self.q2 = (mlp(state_dim + action_dim, 1, cfg.hidden).to(self.device)
                            for _ in range(2))
        self.q1_targ, self.q2_targ = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        self.log_alpha = torch.zeros((), requires_grad=True, device=self.device)
        self.target_entropy = -cfg.target_entropy_scale * float(action_dim)
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr)
        self.opt_q = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=cfg.lr)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=cfg.lr)

    def update(self, s, a, r, s2, d):
        """One SAC step: soft Bellman backup for both critics, actor, temperature, targets."""
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            a2, logp2 = self.actor(s2)
            sa2 = torch.cat([s2, a2], -1)
            q_targ = torch.min(self.q1_targ(sa2), self.q2_targ(sa2)).squeeze(-1)
            y = r + self.cfg.gamma * (1 - d) * (q_targ - alpha * logp2)
        sa = torch.cat([s, a], -1)
        q_loss = F.mse_loss(self.q1(sa).squeeze(-1), y) + F.mse_loss(self.q2(sa).squeeze(-1), y)
        self.opt_q.zero_grad()
        q_loss.backward()
        self.opt_q.step()

        pa, logp = self.actor(s)
        spa = torch.cat([s, pa], -1)
        q_pi = torch.min(self.q1(spa), self.q2(spa)).squeeze(-1)
        actor_loss = (alpha * logp - q_pi).mean()
        self.opt_actor.zero_grad()
        actor_loss.backward()
        self.opt_actor.step()

        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.opt_alpha.zero_grad()
        alpha_loss.backward()
        self.opt_alpha.step()

        with torch.no_grad():
            for net, targ in ((self.q1, self.q1_targ), (self.q2, self.q2_targ)):
                for p, pt in zip(net.parameters(), targ.parameters()):
                    pt.lerp_(p, self.cfg.tau)
        return {"q_loss": float(q_loss.detach()), "actor_loss": float(actor_loss.detach()),
                "alpha": float(alpha), "entropy": float(-logp.detach().mean())}

    def state_dict(self):
        return {k: getattr(self, k).state_dict() for k in
                ("actor", "q1", "q2", "q1_targ", "q2_targ", "opt_actor", "opt_q", "opt_alpha")
                } | {"log_alpha": self.log_alpha.detach().clone()}

    def load_state_dict(self, sd):
        for k, v in sd.items():
            if k == "log_alpha":
                self.log_alpha.data.copy_(v)
            else:
                getattr(self, k).load_state_dict(v)


class Buffer:
    """Transitions (s, a, r, s', done) in preallocated numpy arrays."""

    def __init__(self, state_dim, action_dim, size):
        self.s = np.zeros((size, state_dim), np.float32)
        self.a = np.zeros((size, action_dim), np.float32)
        self.r = np.zeros(size, np.float32)
        self.s2 = np.zeros((size, state_dim), np.float32)
        self.d = np.zeros(size, np.float32)
        self.n, self.i, self.size = 0, 0, size

    def add(self, s, a, r, s2, d):
        for arr, v in ((self.s, s), (self.a, a), (self.r, r), (self.s2, s2), (self.d, d)):
            arr[self.i] = v
        self.i = (self.i + 1) % self.size
        self.n = min(self.n + 1, self.size)

    def sample(self, batch, rng, device="cpu"):
        idx = rng.integers(0, self.n, batch)
        return [torch.as_tensor(x[idx], device=device)
                for x in (self.s, self.a, self.r, self.s2, self.d)]

    def state_dict(self):
        return {k: getattr(self, k)[:self.n] if k in "s a r s2 d".split() else getattr(self, k)
                for k in ("s", "a", "r", "s2", "d", "n", "i")}

    def load_state_dict(self, sd):
        for k in ("s", "a", "r", "s2", "d"):
            getattr(self, k)[:sd["n"]] = sd[k]
        self.n, self.i = int(sd["n"]), int(sd["i"])


def shaped_reward(r, s, s2, index, c, gamma):
    """Potential-based shaping (Ng, Harada & Russell 1999): r + gamma * Phi(s') - Phi(s) with
    Phi(s) = c * s[index]. It leaves the optimal policy unchanged and only makes progress towards
    a high potential pay at once; for quadruped the potential is torso_upright, so rolling from the
    side onto the feet is rewarded when it happens. Used only for the critic's targets in
    training; curves, snapshots and shipped returns are the task's own reward.
    r: (B,), s, s2: (B, D) -> (B,)"""
    return r + c * (gamma * s2[:, index] - s[:, index])


def getup_reward(s2, index):
    """The get-up objective's reward: torso_upright of the state reached, in [-1, 1].
    s2: (B, D) -> (B,)"""
    return s2[:, index]


def evaluate_policy(actor, task, episodes, seed=10_000, deterministic=True, objective="task",
                    max_steps=None):
    """Returns of `episodes` test episodes (dense reward, FENet's action repeat); for the
    'getup' objective, the sum of torso_upright over the episode instead."""
    env = envs.make(task, obs="state", render=False, seed=seed, max_steps=max_steps or None)
    index = env.state_index("torso_upright") if objective == "getup" else None
    returns = []
    for _ in range(episodes):
        row, ret = env.reset(), 0.0
        actor.reset()
        while not row["is_last"]:
            row = env.step(actor.act(row["state"], deterministic))
            ret += float(row["dense_reward"] if index is None else row["state"][index])
        returns.append(ret)
    return returns


def atomic_torch_save(obj, path):
    tmp = Path(str(path) + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def progress_path(task, policy_dir=None):
    """A small committable checkpoint (no replay buffer) so training can span sessions."""
    return Path(policy_dir or POLICY_DIR) / f"{task}_progress.pt"


def train(task, run_dir, cfg, progress=True, policy_dir=None):
    """Train SAC on `task`; resumes from run_dir/checkpoint.pt (all state, replay included) or,
    failing that, from experts/TASK_progress.pt (networks, optimisers, counters: the replay
    refills from the policy). Keeps an actor snapshot with its measured test return at every
    evaluation (run_dir/snapshots, curve.csv). One training per run folder: a second one there
    stops with rundir.CheckpointError naming the first one's PID (rundir.hold)."""
    cfg.check()
    device = resolve_device(cfg.device)  # both ValueErrors, before any folder is made
    run_dir = Path(run_dir)
    (run_dir / "snapshots").mkdir(parents=True, exist_ok=True)
    with rundir.hold(run_dir):
        return _train(task, run_dir, cfg, progress, policy_dir, device)


def _train(task, run_dir, cfg, progress, policy_dir, device):
    from tqdm import tqdm
    torch.set_num_threads(1)  # small networks: one thread is fastest, and leaves a core free
    env = envs.make(task, obs="state", render=False, seed=cfg.seed,
                    max_steps=cfg.episode_steps or None)
    torch.manual_seed(cfg.seed)  # before the networks: their initial weights follow the seed
    sac = SAC(env.state_dim, env.action_dim, cfg, device)
    buf = Buffer(env.state_dim, env.action_dim, min(cfg.buffer, cfg.steps))
    rng = np.random.default_rng(cfg.seed)
    upright = (env.state_index("torso_upright")
               if cfg.upright_shaping or cfg.objective == "getup" else None)
    step, curve = 0, []
    ckpt = run_dir / "checkpoint.pt"
    if ckpt.exists():
        sd = torch.load(ckpt, weights_only=False, map_location=device)
        sac.load_state_dict(sd["sac"])
        buf.load_state_dict(sd["buffer"])
        step, curve = sd["step"], sd["curve"]
        rng.bit_generator.state = sd["rng"]
        torch.set_rng_state(sd["torch_rng"].cpu())
        env.set_rng_state(sd["env_rng"])
    elif progress_path(task, policy_dir).exists():
        sd = torch.load(progress_path(task, policy_dir), weights_only=False, map_location=device)
        sac.load_state_dict(sd["sac"])
        step, curve = sd["step"], sd["curve"]
        print(f"resuming {task} at step {step} from {progress_path(task, policy_dir)} (the "
              "replay refills)", file=sys.stderr)
    if step >= cfg.steps and not any((run_dir / "snapshots").glob("step_*.pt")):
        raise AlreadyTrained(
            f"{task}: training is already at step {step} of --steps {cfg.steps} "
            f"({progress_path(task, policy_dir) if not ckpt.exists() else ckpt}), and the "
            f"experts shipped in {policy_dir or POLICY_DIR} are its export. Give --steps above "
            f"{step} to train further, or --policy-dir NEW_DIR --run-dir NEW_DIR to train anew")
    (run_dir / "config.json").write_text(json.dumps(asdict(cfg) | {"task": task}, indent=2))
    bar = tqdm(total=cfg.steps, initial=step, desc=f"SAC {task}", unit="step", disable=not progress,
               dynamic_ncols=True, mininterval=1 if sys.stderr.isatty() else 60)
    row, info = env.reset(), {}

    def save():
        atomic_torch_save({"sac": sac.state_dict(), "buffer": buf.state_dict(), "step": step,
                            "curve": curve, "rng": rng.bit_generator.state,
                            "torch_rng": torch.get_rng_state(), "env_rng": env.rng_state()}, ckpt)
        path = progress_path(task, policy_dir)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_torch_save({"sac": sac.state_dict(), "step": step, "curve": curve}, path)

    try:
        while step < cfg.steps:
            # a stop waits for the step to be taken and counted whole (its transition in
            # the buffer, its update, its evaluation), then check_stop raises it
            with stop_deferred():
                s = row["state"]
                if step < cfg.start_steps:
                    a = rng.uniform(-1, 1, env.action_dim).astype(np.float32)
                else:
                    a = sac.actor.act(s, deterministic=False)
                row = env.step(a)
                buf.add(s, a, row["reward"], row["state"], float(row["is_terminal"]))
                if row["is_last"]:
                    row = env.reset()
                if buf.n >= cfg.start_steps:  # as many steps as a fresh run explores at random
                    s_, a_, r_, s2_, d_ = buf.sample(cfg.batch, rng, sac.device)
                    if cfg.objective == "getup":
                        r_ = getup_reward(s2_, upright)
                    if cfg.upright_shaping:
                        r_ = shaped_reward(r_, s_, s2_, upright, cfg.upright_shaping, cfg.gamma)
                    info = sac.update(s_, a_, r_, s2_, d_)
                step += 1
                bar.update(1)
                if step % cfg.eval_every == 0:
                    returns = evaluate_policy(sac.actor, task, cfg.eval_episodes,
                                              objective=cfg.objective, max_steps=cfg.episode_steps)
                    curve.append({"step": step, "sim_steps": step * env.action_repeat,
                                  "return_mean": float(np.mean(returns)),
                                  "return_std": float(np.std(returns)), **info})
                    actor_cpu = {k: v.cpu() for k, v in sac.actor.state_dict().items()}
                    torch.save({"actor": actor_cpu, "dims": sac.actor.dims,
                                "step": step, "return_mean": curve[-1]["return_mean"]},
                               run_dir / "snapshots" / f"step_{step:08d}.pt")
                    with open(run_dir / "curve.csv", "w", newline="") as f:
                        w = csv.DictWriter(f, fieldnames=list(curve[-1]))
                        w.writeheader()
                        w.writerows(curve)
                    bar.set_postfix(test_return=f"{curve[-1]['return_mean']:.0f}")
                if step % cfg.checkpoint_every == 0:
                    save()
            check_stop()
    except KeyboardInterrupt:
        print("\ninterrupted: saving checkpoint", file=sys.stderr)
        save()
        raise
    save()
    bar.close()
    return curve
