"""Every hyperparameter of FENet in one dataclass, with the paper's symbol and Appendix A default.

The command-line flags of train.py and baselines.py are generated from these fields
(`add_arguments`), so a flag and its documentation cannot drift apart.
"""
import argparse
import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Optional

import envs

MODES = ("imitation_rl", "imitation_pretrained_rl", "rl_only", "imitation_only")  # Sec. 4.4
DEVICES = ("auto", "cpu", "cuda")  # --device: runtime.resolve_device turns "auto" into another


def doc(text, **kwargs):
    return field(metadata={"help": text}, **kwargs)


@dataclass
class Config:
    # -- experiment -------------------------------------------------------------------------
    task: str = doc("DeepMind Control task, 'domain_task' (paper: cheetah_run, walker_walk, "
                    "quadruped_walk)", default="walker_walk")
    sparse: bool = doc("sparse rewards, Sec. 4.2: simulator-step rewards below 0.5 become 0",
                       default=False)
    obs: str = doc("observation kind: 'pixels' (paper, 64x64x3) or 'state' (CPU experiments)",
                   default="pixels")
    mode: str = doc("training mode, Sec. 4.4 ablation: " + ", ".join(MODES),
                    default="imitation_rl")
    expert: str = doc("expert quality for D_E, Sec. 4.3: 'optimal' or 'suboptimal'",
                      default="optimal")
    expert_dir: Optional[str] = doc("directory of expert .npz episodes, V-D4RL's too; unset: "
                                    "D_E recorded by --expert's shipped policy", default=None)
    seed: int = doc("seed for random, numpy, torch and the environment", default=0)
    device: str = doc("'auto' (cuda when available), 'cpu' or 'cuda'", default="auto")
    logdir: str = doc("parent directory of run directories", default="runs")
    threads: Optional[int] = doc("torch CPU threads (default: torch's choice); 1 is fastest for "
                                 "state models and when other jobs share the CPU", default=None)
    episodes: int = doc("environment episodes collected after the seed episodes (the 'while "
                        "not converged' loop of Algorithm 1)", default=500)
    # -- Algorithm 1 inputs, Appendix A ------------------------------------------------------
    seed_episodes: int = doc("S, random seed episodes in D_A (paper 40)", default=40)
    expert_episodes: int = doc("N, expert episodes in D_E (paper 10,000; 100 here, so that a "
                               "run starts in minutes)", default=100)
    collect_interval: int = doc("C, update steps per collected episode (paper 100)",
                                default=100)
    batch_size: Optional[int] = doc("B, chunks per dataset; default 25 for imitation_rl, 50 for "
                                    "the other modes (paper)", default=None)
    chunk_length: int = doc("L, rows per chunk (paper 50)", default=50)
    burn_in: int = doc("burn-in rows per chunk that only recover h_t (paper 20)", default=20)
    start_chunk_weight: Optional[float] = doc(
        "how many times as likely the chunk whose first loss row is an episode's first row is "
        "as any other chunk; default L - burn_in (30), so that row 0 enters the losses as often "
        "as a mid-episode row (NOTES decision 21); 1: every chunk start equally likely",
        default=None)
    episode_starts: bool = doc("chunks may begin up to burn_in rows before an episode, the state "
                               "reset to its initial value at the first row, so the losses also "
                               "cover an episode's first burn_in rows from the state acting starts "
                               "in (NOTES decision 19); off: chunks lie inside episodes and those "
                               "rows are never learned", default=True)
    lr: float = doc("alpha, Adam learning rate for theta, phi, psi, omega (paper 1e-3)",
                    default=1e-3)
    grad_clip: float = doc("gradient norms above this are scaled down (paper 1000)",
                           default=1000.0)
    gamma: float = doc("gamma, discount factor (paper 0.99)", default=0.99)
    target_rate: float = doc("rho, target smoothing rate: omega_targ moves this fraction toward "
                             "omega per update (paper 0.01)", default=0.01)
    expl_noise: float = doc("std of the Normal(0, .) action exploration noise (paper 0.3)",
                            default=0.3)
    free_nats: float = doc("floor on KL(q(u_t)||p(u_t)) between hidden states (paper 3)",
                           default=3.0)
    policy_kl_floor: float = doc("floor on KL(q_psi||p_theta) between policies (paper 0.6)",
                                 default=0.6)
    reward_scale: float = doc("scale of the reward-related loss in F (paper 100)",
                              default=100.0)
    policy_prior_scale: float = doc("scale of the policy-prior-related loss in F (paper 10)",
                                    default=10.0)
    pretrain_episodes: int = doc("imitation_pretrained_rl only: episodes of F_IL before F_RL "
                                 "takes over (paper silent)", default=100)
    prior_on_agent_data: bool = doc("fit the policy prior -ln p(a_t|u_t,h_t) on agent data too, "
                                    "as F_t is written (Sec. 3.3); off: on expert data "
                                    "only, the prior 'encodes experts' behavior' (Sec. 3.1; "
                                    "NOTES decision 11)", default=False)
    # -- weights of the terms of G (paper: all 1) --------------------------------------------
    scales_in_g: bool = doc("apply the Appendix A scales to the terms of G as well: r^ x "
                            "reward_scale and KL(q_psi||p_theta) x policy_prior_scale (NOTES "
                            "decision 8); off: they scale the likelihoods of F only",
                            default=False)
    epistemic_weight: float = doc("weight of -KL(q_phi(u|h,o^)||q(u)) in G^RL", default=1.0)
    g_reward_weight: float = doc("weight of -r^ in G^RL", default=1.0)
    policy_kl_weight: float = doc("weight of KL(q_psi||p_theta) in G^IL and G^RL", default=1.0)
    policy_kl_at_filtered: bool = doc(
        "also take G^IL's policy KL, unfloored, at the filtered expert states where q_psi acts "
        "(NOTES decision 22); --no-policy-kl-at-filtered: only at the imagined u_{t+1}, as eq. "
        "(imitationG) writes it", default=True)
    # -- networks, Sec. 3.3 and Appendix A ---------------------------------------------------
    deter_size: int = doc("size of h_t, the GRU state (PlaNet 200)", default=200)
    stoch_size: int = doc("size of u_t (PlaNet 30)", default=30)
    hidden_size: int = doc("units of every dense layer (paper 200)", default=200)
    cnn_depth: int = doc("channels of the first conv layer (World Models / PlaNet 32)",
                         default=32)
    embed_size: int = doc("encoder output size for state observations (pixels: 1024)",
                          default=1024)
    amp: bool = doc("bfloat16 autocast in the convolutional encoder and decoder (~1.5x faster "
                    "on a CPU with AMX, see NOTES.md) and in PlaNet's CEM rollout (returns summed "
                    "in float32); float32 where the hardware has no bfloat16 (it says so); "
                    "off: float32 as the paper", default=False)
    standardize: bool = doc("feed and predict state vectors standardised by the mean and std of "
                            "D_E, or of the seed episodes without expert data (NOTES decision "
                            "17); --no-standardize: raw states. Pixels always scale to "
                            "[-0.5, 0.5]", default=True)
    min_std: float = doc("minimum std of state prior and posterior (PlaNet 0.1)", default=0.1)
    obs_std: float = doc("fixed std of the observation likelihood p(o_t|u_t,h_t)", default=1.0)
    reward_std: float = doc("fixed std of the reward likelihood p(r_{t-1}|u_t,h_t)",
                            default=1.0)
    action_std: float = doc("sigma_a, fixed std of the policy prior and posterior: 0.3, the std "
                            "of Appendix A's exploration noise, so acting samples q_psi (NOTES "
                            "decision 1); 1: the unit reading", default=0.3)
    # -- environment -------------------------------------------------------------------------
    action_repeat: Optional[int] = doc("R; default from the paper (cheetah 4, walker and "
                                       "quadruped 2)", default=None)
    max_episode_steps: Optional[int] = doc("cut episodes to this many agent steps (tiny runs); "
                                           "default: 1000 simulator steps", default=None)
    fast_render: bool = doc("shadowsize=0, offsamples=0, one reused camera (~8x faster); "
                            "--no-fast-render for MuJoCo's default quality", default=True)
    # -- evaluation, logging, checkpoints ----------------------------------------------------
    eval_every: int = doc("K, evaluate every K collected episodes", default=10)
    eval_episodes: int = doc("E, test episodes without noise per evaluation (paper 10)",
                             default=10)
    video: bool = doc("save a GIF of one test episode at each evaluation", default=True)
    checkpoint_every: int = doc("write checkpoint.pt every this many episodes", default=5)
    tiny: bool = doc("tiny networks and budgets: runs in seconds on a CPU (tests, first looks); "
                     "a flag given on the command line wins over it",
                     default=False)

    def resolved(self, given=()):
        """Apply --tiny, fill the defaults that depend on other fields, check values.
        given: names of the fields set on the command line (given_flags); the --tiny preset
        never overrides them, even where they equal the default. Elsewhere it overrides the
        fields still at their default."""
        cfg = dataclasses.replace(self)
        if cfg.tiny:
            for k, v in self.tiny_overrides().items():
                if k not in given and getattr(cfg, k) == getattr(type(cfg), k):
                    setattr(cfg, k, v)
        if cfg.start_chunk_weight is None:  # NOTES decision 21
            cfg.start_chunk_weight = (float(cfg.chunk_length - cfg.burn_in)
                                      if cfg.episode_starts else 1.0)
        if cfg.batch_size is None:
            cfg.batch_size = 25 if cfg.mode == "imitation_rl" else 50  # Appendix A
        cfg.check()
        return cfg

    @staticmethod
    def tiny_overrides():
        return TINY

    def check(self):
        check_fields(self, choices={"obs": ("pixels", "state"), "mode": MODES,
                                    "expert": ("optimal", "suboptimal"), "device": DEVICES})
        if not 0 <= self.burn_in < self.chunk_length - 2:
            raise ValueError(f"--burn-in {self.burn_in} must be >= 0 and leave at least 3 rows of "
                             f"the --chunk-length {self.chunk_length} for the losses")
        if self.start_chunk_weight is not None and not self.start_chunk_weight > 0:
            raise ValueError(f"--start-chunk-weight {self.start_chunk_weight} must be > 0 "
                             "(1: every chunk start equally likely)")
        check_fields(self, at_least_one=(
            "episodes", "collect_interval", "batch_size", "eval_every", "checkpoint_every",
            "eval_episodes", "deter_size", "stoch_size", "hidden_size", "cnn_depth", "embed_size",
            "threads", "action_repeat", "max_episode_steps"), ranges=RANGES)
        used = self.data_at_first_update()
        for name, data, need in (("expert_episodes", "expert", "chunks of D_E"),
                                 ("seed_episodes", "agent", "chunks of D_A")):
            given = f"{flag(name)} {getattr(self, name)}"
            if getattr(self, name) < 0:
                raise ValueError(f"{given} must be >= 0")
            if getattr(self, name) < 1 and data in used:
                raise ValueError(f"{given}: {self.learner()} draws {need} from its first "
                                 "update on, so give at least 1")
        envs.split_task(self.task)  # a ValueError naming the valid tasks
        repeat = self.action_repeat or envs.default_action_repeat(self.task)
        rows = envs.episode_steps(self.task, repeat, self.max_episode_steps) + 1  # o_0 .. o_T
        if rows < self.chunk_length:  # no chunk could be drawn, after the seed episodes
            cut = self.max_episode_steps is not None and rows == self.max_episode_steps + 1
            raise ValueError(
                f"--max-episode-steps {self.max_episode_steps} gives episodes of {rows} rows, "
                f"fewer than --chunk-length {self.chunk_length}: raise it or lower --chunk-length"
                if cut else f"{self.task}'s episodes at action repeat {repeat} have {rows} rows "
                f"({envs.SIM_STEPS} simulator steps), fewer than --chunk-length "
                f"{self.chunk_length}: lower --chunk-length")

    def learner(self):
        """What learns, in an error message."""
        return f"--mode {self.mode}"

    def unread(self):
        """Fields this run's learner never reads: a flag given for one of them is a warning."""
        return () if self.mode == "imitation_pretrained_rl" else ("pretrain_episodes",)

    def data_at_first_update(self):
        """The replays ('expert' D_E, 'agent' D_A) the first update step draws chunks from."""
        return phase_of(self.mode, 0, self.pretrain_episodes)


def phase_of(mode, episode, pretrain_episodes):
    """Which datasets a mode (Sec. 4.4) trains on at `episode`: a subset of {'expert', 'agent'}."""
    if mode == "imitation_rl":
        return {"expert", "agent"}
    if mode == "imitation_only":
        return {"expert"}
    if mode == "rl_only":
        return {"agent"}
    return {"expert"} if episode < pretrain_episodes else {"agent"}


def check_fields(cfg, choices=None, at_least_one=(), ranges=()):
    """ValueError naming the flag for the first field of cfg (a config dataclass) outside what it
    may take, in this order: choices {field: allowed values}; at_least_one, fields that must be
    >= 1 (None passes: left to a default); ranges, (field, test, what it must be) triples."""
    for name, allowed in (choices or {}).items():
        if getattr(cfg, name) not in allowed:
            raise ValueError(f"{flag(name)} {getattr(cfg, name)!r} is not one "
                             f"of {', '.join(allowed)}")
    for name in at_least_one:
        if getattr(cfg, name) is not None and getattr(cfg, name) < 1:
            raise ValueError(f"{flag(name)} must be >= 1")
    for name, ok, what in ranges:
        if not ok(getattr(cfg, name)):
            raise ValueError(f"{flag(name)} {getattr(cfg, name)} must be {what}")


# Range checks of Config.check beyond ">= 1": (field, test, what the message says it must be).
# numpy and dm_control take seeds in [0, 2^32); train.py's test environment is seeded seed + 10,000
SEED_MAX = 2**32 - 1 - 10_000
RANGES = (
    ("lr", lambda x: x > 0, "> 0"),
    ("grad_clip", lambda x: x > 0, "> 0"),
    ("gamma", lambda x: 0 <= x <= 1, "in [0, 1]"),
    ("target_rate", lambda x: 0 <= x <= 1, "in [0, 1] (0: the target stays where it began)"),
    ("expl_noise", lambda x: x >= 0, ">= 0"),
    ("free_nats", lambda x: x >= 0, ">= 0"),
    ("policy_kl_floor", lambda x: x >= 0, ">= 0"),
    ("reward_scale", lambda x: x >= 0, ">= 0"),
    ("policy_prior_scale", lambda x: x >= 0, ">= 0"),
    ("pretrain_episodes", lambda x: x >= 0, ">= 0"),
    ("min_std", lambda x: x >= 0, ">= 0"),
    ("obs_std", lambda x: x > 0, "> 0"),
    ("reward_std", lambda x: x > 0, "> 0"),
    ("action_std", lambda x: x > 0, "> 0"),
    ("seed", lambda x: 0 <= x <= SEED_MAX, f"in [0, {SEED_MAX}]"),
)


# The fields that --resume takes from the command line over the saved config: where and how
# long a run goes on, never what it computes (train.parse; sweep.py's contradictions skip them).
RESUME_CHANGES = ("episodes", "device", "threads")

# What a run whose saved config.json predates a field did: --resume reads a missing field as
# this, not as today's default, so an old run goes on as it began (sweep.py compares with it).
BEFORE = {"episode_starts": False, "start_chunk_weight": 1.0, "policy_kl_at_filtered": False,
          "compile": False, "plan_amp": False, "plan_int8": False}


def saved_config(saved, cls=Config):
    """The fields of `cls` in a saved config.json dict, fields it predates filled from BEFORE."""
    known = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in {**BEFORE, **saved}.items() if k in known}


# --tiny: overrides of fields still at their defaults.
TINY = dict(episodes=2, seed_episodes=1, expert_episodes=2, collect_interval=2, chunk_length=8,
            burn_in=2, deter_size=16, stoch_size=4, hidden_size=16, cnn_depth=4, embed_size=16,
            max_episode_steps=20, eval_every=2, eval_episodes=1, checkpoint_every=1,
            pretrain_episodes=1, batch_size=3)


def flag(name):
    """A field's command-line flag: chunk_length -> --chunk-length."""
    return "--" + name.replace("_", "-")


def value_index(argv, name):
    """Where the value of flag `name` (e.g. "--threads") sits in argv, a list of words as a sweep
    writes them ("--threads", "2"); None where the flag is absent or last, with no value after
    it."""
    words = list(argv[:-1])
    return words.index(name) + 1 if name in words else None


def add_arguments(parser, cls=Config):
    """One flag per field: --chunk-length, --sparse/--no-sparse, ..."""
    for f in dataclasses.fields(cls):  # a None default is left to the help, which says it
        helptext = f.metadata["help"] + ("" if f.default is None else f" (default: {f.default})")
        if f.type is bool:
            parser.add_argument(flag(f.name), action=argparse.BooleanOptionalAction,
                                default=f.default, help=helptext)
        else:
            kind = {Optional[int]: int, Optional[float]: float,
                    Optional[str]: str}.get(f.type, f.type)
            parser.add_argument(flag(f.name), type=kind, default=f.default, help=helptext)
    return parser


def given_flags(parser, argv):
    """Names of the fields whose flags appear in argv, whatever their values."""
    quiet = copy.deepcopy(parser)
    for action in quiet._actions:  # a parser that fills in no defaults
        action.default = argparse.SUPPRESS
    return set(vars(quiet.parse_args(argv)))


def from_args(args, cls=Config):
    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)})
