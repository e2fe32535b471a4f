"""Episode files and the chunk datasets D_E (expert) and D_A (agent) of Algorithm 1.

One episode per compressed .npz file, keys compatible with the Dreamer / V-D4RL pixel datasets.
Time indexing (row t of every key belongs together; T agent steps give T+1 rows):

    row t        0          1          2        ...      T
    image      o_0        o_1        o_2               o_T        uint8 (T+1, 64, 64, 3)
    state      s_0        s_1        s_2               s_T        float32 (T+1, D), optional
    action     0          a_0        a_1               a_{T-1}    float32 (T+1, A): led to o_t
    reward     0          r_0        r_1               r_{T-1}    float32 (T+1,): came with o_t
    is_first   1          0          0                 0
    is_last    0          0          0                 1

So row t carries exactly what the RSSM needs at time t (Sec. 3.3): h_t = f(h_{t-1}, u_{t-1},
a_{t-1}) consumes action[t], the reward likelihood p(r_{t-1}|u_t, h_t) predicts reward[t], and the
policy prior p(a_t|u_t, h_t) is fitted to action[t+1].
"""
import collections
import contextlib
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

REQUIRED = ("action", "reward", "discount", "is_first", "is_last", "is_terminal")
OBS_KEYS = ("image", "state")
META = ("task", "action_repeat")  # 0-d arrays: where an episode comes from (episode_from_rows)


class EpisodeError(ValueError):
    """A bad episode file; the message names the file and the problem."""


def save_episode(path, episode):
    """Validate and write `episode` to `path` atomically (temporary file, then os.replace)."""
    path = Path(path)
    validate(episode, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.chmod(tmp, 0o666 & ~umask)  # as open() would; mkstemp's 0600 hides it from others
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **episode)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def load_episode(path, keys=None):
    """Load (only `keys`, if given) from one .npz episode, validated. Raises EpisodeError."""
    path = Path(path)
    with open(path, "rb") if path.is_file() else contextlib.nullcontext() as f:
        magic = f.read(2) if f else b"PK"
    if magic != b"PK":  # not a zip archive: np.load would report "pickled data"
        raise EpisodeError(f"{path}: not an episode (not a .npz archive); delete or re-record it")
    try:
        with np.load(path, allow_pickle=False) as f:
            names = set(f.files)
            wanted = [k for k in f.files
                      if keys is None or k in keys or k in REQUIRED or k in META]
            missing = [k for k in (keys or ()) if k not in names]
            if missing:
                raise EpisodeError(f"{path}: missing key(s) {missing}; it has {sorted(names)}")
            episode = {k: f[k] for k in wanted}
    except EpisodeError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise EpisodeError(f"{path}: not a readable .npz episode ({type(e).__name__}: {e}); "
                           "delete or re-record it") from e
    if not any(k in names for k in OBS_KEYS):
        raise EpisodeError(f"{path}: has neither 'image' nor 'state' observations")
    return validate(_normalise(episode), path, need_obs=False)


def _normalise(ep):
    """Accept V-D4RL variants: (T+1, 1) rewards/discounts, float64 actions."""
    for k in ("reward", "discount"):
        if k in ep and ep[k].ndim == 2 and ep[k].shape[1] == 1:
            ep[k] = ep[k][:, 0]
    for k in ("action", "reward", "discount", "state", "dense_reward", "sparse_reward"):
        if k in ep and np.issubdtype(ep[k].dtype, np.floating):
            ep[k] = ep[k].astype(np.float32, copy=False)
    for k in ("is_first", "is_last", "is_terminal"):
        if k in ep:
            ep[k] = ep[k].astype(bool, copy=False)
    return ep


def validate(ep, path="<episode>", need_obs=True):
    """Check keys, shapes and dtypes; return `ep` or raise EpisodeError naming the problem."""
    missing = [k for k in REQUIRED if k not in ep]
    if missing:
        raise EpisodeError(f"{path}: missing key(s) {missing}; it has {sorted(ep)}")
    if need_obs and not any(k in ep for k in OBS_KEYS):
        raise EpisodeError(f"{path}: has neither 'image' nor 'state' observations")
    n = len(ep["action"])
    if n < 2:
        raise EpisodeError(f"{path}: {n} rows; an episode needs at least 2 (o_0 and o_1)")
    expect = {"action": 2, "reward": 1, "discount": 1, "is_first": 1, "is_last": 1,
              "is_terminal": 1, "image": 4, "state": 2, "dense_reward": 1, "sparse_reward": 1}
    for k, ndim in expect.items():
        if k not in ep:
            continue
        v = np.asarray(ep[k])
        if v.ndim != ndim or len(v) != n:
            raise EpisodeError(f"{path}: key {k!r} has shape {v.shape}, expected {ndim} dims "
                               f"with {n} rows (as 'action')")
    if "image" in ep:
        if ep["image"].dtype != np.uint8 or ep["image"].shape[-1] != 3:
            raise EpisodeError(f"{path}: 'image' must be uint8 (T+1, H, W, 3), got "
                               f"{ep['image'].dtype} {ep['image'].shape}")
    for k in META:
        if k in ep and np.asarray(ep[k]).ndim != 0:
            raise EpisodeError(f"{path}: {k!r} must be a single value, got shape "
                               f"{np.asarray(ep[k]).shape}")
    for k in ("action", "reward", "state"):
        if k in ep and not np.issubdtype(np.asarray(ep[k]).dtype, np.floating):
            raise EpisodeError(f"{path}: {k!r} must be floating point, got {ep[k].dtype}")
    return ep


def episode_from_rows(rows, actions, task=None, action_repeat=None):
    """Stack env rows (envs.DMCEnv) and the T actions taken into one episode dict, recording
    the task and action repeat it comes from (META) when given.

    `actions[t]` is a_t, taken at o_t; it is stored in row t+1 (see the table above).
    """
    assert len(rows) == len(actions) + 1, (len(rows), len(actions))
    ep = {k: np.stack([r[k] for r in rows]) for k in rows[0]}
    a = np.asarray(actions, np.float32)
    ep["action"] = np.concatenate([np.zeros_like(a[:1]), a], 0)
    for k, v in (("task", task), ("action_repeat", action_repeat)):
        if v is not None:
            ep[k] = np.array(v)
    return _normalise(ep)


def meta(episode):
    """{'task': str, 'action_repeat': int} as far as the episode records them (META)."""
    return {k: episode[k].item() for k in META if k in episode}


class EpisodeDataset:
    """A set of episodes sampled as B chunks of L consecutive rows, never across episodes.

    Episodes live on disk (`directory`, one .npz each) and/or in memory. Disk episodes are read on
    demand through an LRU cache bounded by `cache_bytes`, so a dataset of 10,000 expert episodes
    (~60 GB of uint8 pixels) need not fit in RAM. Images stay uint8 until a batch is formed.
    """

    def __init__(self, directory=None, keys=("image", "action", "reward"), cache_bytes=2 << 30,
                 limit=None, aliases=None):
        self.keys, self.cache_bytes = tuple(keys), cache_bytes
        self.sources = {k: (aliases or {}).get(k, k) for k in self.keys}  # key -> key in file
        self._paths, self._lengths, self._memory = [], [], []  # _memory[i]: dict or None
        self._cache, self._cached_bytes = collections.OrderedDict(), 0
        self.directory = Path(directory) if directory is not None else None
        if self.directory is not None:
            files = sorted(self.directory.glob("*.npz"))[:limit]
            for p in files:
                ep = load_episode(p, keys=("reward",))
                self._append(p, len(ep["reward"]), None)

    def __len__(self):
        return len(self._lengths)

    @property
    def steps(self):
        """Agent steps held: T per episode of T+1 rows."""
        return int(sum(self._lengths)) - len(self)

    def _append(self, path, length, episode):
        self._paths.append(path)
        self._lengths.append(length)
        self._memory.append(episode)

    def add(self, episode, path=None):
        """Add an episode. With `path` it is written there atomically and only cached in memory
        (so D_A, like D_E, is bounded by `cache_bytes`); without, it is kept in memory."""
        validate(episode)
        kept = {k: episode[k] for k in self.keys if k in episode}
        if path is None:
            self._append(None, len(episode["action"]), kept)
            return
        save_episode(path, episode)
        self._append(Path(path), len(episode["action"]), None)
        self._remember(len(self) - 1, kept)

    def episode(self, i):
        if self._memory[i] is not None:
            return self._memory[i]
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        ep = load_episode(self._paths[i], keys=tuple(self.sources.values()))
        return self._remember(i, {k: ep[src] for k, src in self.sources.items()})

    def _remember(self, i, ep):
        self._cache[i] = ep
        self._cached_bytes += sum(v.nbytes for v in ep.values())
        while self._cached_bytes > self.cache_bytes and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            self._cached_bytes -= sum(v.nbytes for v in old.values())
        return ep

    def sample(self, batch, length, rng, before=0, start_weight=1.0):
        """B chunks of L rows, batch-major: {key: (B, L, ...)} plus "is_first" (B, L) bool.

        A chunk lies inside one episode, or begins up to `before` rows ahead of its first row:
        those rows repeat row 0 and are marked by "is_first" at the episode's true first row,
        where the model resets its state (train.py passes the burn-in, so the padding stays in
        the burn-in and the losses reach the episode's first rows from its true initial state).
        An episode is drawn with probability proportional to its number of chunk starts, so
        every chunk start is equally likely (uniform over chunks). start_weight > 1 makes the
        earliest start (-before, the chunk whose first loss row is the episode's row 0) that many
        times as likely as any other (issue 11: rows near an episode's start reach few chunks).
        """
        lengths = np.asarray(self._lengths)
        starts = np.where(lengths >= length, lengths - length + 1 + before, 0)
        if starts.sum() == 0:
            raise ValueError(f"no episode has {length} rows to sample a chunk of length {length} "
                             f"(longest has {lengths.max() if len(lengths) else 0})")
        mass = np.where(starts > 0, starts + start_weight - 1.0, 0.0)
        idx = rng.choice(len(lengths), size=batch, p=mass / mass.sum())
        chunks = collections.defaultdict(list)
        for i in idx:
            ep = self.episode(i)
            if start_weight == 1.0:  # uniform: the same draws as before the weight existed
                s = int(rng.integers(0, starts[i])) - before  # s < 0: starts before the episode
            else:
                u = rng.random() * mass[i]  # [0, w): the earliest start, then one per start
                s = (0 if u < start_weight else int(u - start_weight) + 1) - before
                s = min(s, starts[i] - 1 - before)
            pad = max(-s, 0)
            for k in self.keys:
                rows = ep[k][max(s, 0):s + length]
                chunks[k].append(np.concatenate([np.repeat(rows[:1], pad, 0), rows]) if pad
                                 else rows)
            first = np.zeros(length, bool)
            if s <= 0:
                first[pad] = True
            chunks["is_first"].append(first)
        return {k: np.stack(v) for k, v in chunks.items()}

def random_chunks(batch, length, obs_shape, action_dim, seed=0):
    """B chunks of L random rows in sample()'s format, no episode starts: for timing and tests.
    obs_shape (H, W, 3) gives uint8 "image", (D,) float32 "state"."""
    rng = np.random.default_rng(seed)
    lead = (batch, length)
    if len(obs_shape) == 3:
        obs = {"image": rng.integers(0, 256, (*lead, *obs_shape), dtype=np.uint8)}
    else:
        obs = {"state": rng.standard_normal((*lead, *obs_shape), dtype=np.float32)}
    return {**obs, "action": rng.uniform(-1, 1, (*lead, action_dim)).astype(np.float32),
            "reward": rng.random(lead, dtype=np.float32), "is_first": np.zeros(lead, bool)}


def moments(datasets, key):
    """Per-dimension mean and std of `key` over every row of every episode of `datasets`, pooled
    (float64 sums): the state standardisation of rssm.Standardize. Returns two (D,) arrays."""
    n, total, squares = 0, 0.0, 0.0
    for data in datasets:
        for i in range(len(data)):
            x = np.asarray(data.episode(i)[key], np.float64)
            n, total, squares = n + len(x), total + x.sum(0), squares + (x ** 2).sum(0)
    if n == 0:
        raise ValueError(f"no {key!r} rows to compute the standardisation from")
    mean = total / n
    return mean, np.sqrt(np.maximum(squares / n - mean ** 2, 0.0))
