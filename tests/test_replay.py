from pathlib import Path

import numpy as np
import pytest

import replay


def fake_episode(T=10, A=2, seed=0, image=True, offset=0):
    rng = np.random.default_rng(seed)
    ep = {"action": rng.uniform(-1, 1, (T + 1, A)).astype(np.float32),
          "reward": (np.arange(T + 1) + offset).astype(np.float32),  # row index, to trace chunks
          "discount": np.ones(T + 1, np.float32),
          "is_first": np.eye(1, T + 1, 0, dtype=bool)[0], "is_last": np.eye(1, T + 1, T,
                                                                              dtype=bool)[0],
          "is_terminal": np.zeros(T + 1, bool),
          "state": rng.normal(size=(T + 1, 5)).astype(np.float32)}
    ep["action"][0] = 0
    if image:
        ep["image"] = rng.integers(0, 255, (T + 1, 64, 64, 3), dtype=np.uint8)
    return ep


def test_npz_round_trip(tmp_path):
    ep = fake_episode()
    replay.save_episode(tmp_path / "new" / "dir" / "ep.npz", ep)  # folders made as needed
    back = replay.load_episode(tmp_path / "new" / "dir" / "ep.npz")
    assert set(back) == set(ep)
    for k in ep:
        np.testing.assert_array_equal(back[k], ep[k])
        assert back[k].dtype == ep[k].dtype


def test_atomic_write_leaves_no_partial_file(tmp_path, monkeypatch):
    def crash(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(np, "savez_compressed", crash)
    with pytest.raises(KeyboardInterrupt):
        replay.save_episode(tmp_path / "ep.npz", fake_episode())
    assert list(tmp_path.iterdir()) == []


def test_corrupt_file_error_names_file(tmp_path):
    path = tmp_path / "bad.npz"
    replay.save_episode(path, fake_episode())
    path.write_bytes(path.read_bytes()[:100])  # truncated, as a crash mid-copy would leave it
    with pytest.raises(replay.EpisodeError, match="bad.npz.*not a readable") as error:
        replay.load_episode(path)
    assert str(error.value).endswith("; delete or re-record it")  # the fix, named


@pytest.mark.parametrize("change,message", [
    (lambda e: e.pop("is_first"), "missing key"),
    (lambda e: e.update(image=e["image"].astype(np.float32)), "uint8"),
    (lambda e: e.update(reward=e["reward"][:-1]), "'reward' has shape"),
    (lambda e: (e.pop("image"), e.pop("state")), "neither"),
    (lambda e: e.update(task=np.array(["walker_walk"] * 2)), "'task' must be a single value"),
    (lambda e: e.update({k: v[:1] for k, v in e.items()}), "1 rows; an episode needs at least 2"),
])
def test_validation_names_problem(tmp_path, change, message):
    ep = fake_episode()
    change(ep)
    np.savez_compressed(tmp_path / "x.npz", **ep)
    with pytest.raises(replay.EpisodeError, match=message) as error:
        replay.load_episode(tmp_path / "x.npz")
    assert str(error.value).startswith(str(tmp_path / "x.npz"))  # the file is named
    with pytest.raises(replay.EpisodeError, match=message) as error:
        replay.save_episode(tmp_path / "y.npz", ep)  # nothing invalid is written
    assert str(error.value).startswith(str(tmp_path / "y.npz"))
    assert not (tmp_path / "y.npz").exists()


SHAPES = {"action": 2, "reward": 1, "discount": 1, "is_first": 1, "is_last": 1,
          "is_terminal": 1, "image": 4, "state": 2, "dense_reward": 1, "sparse_reward": 1}


@pytest.mark.parametrize("key", SHAPES)
def test_every_key_of_the_wrong_rows_or_dims_is_refused_by_name(key):
    ep = fake_episode()
    ep["dense_reward"] = ep["sparse_reward"] = ep["reward"]
    short = {**ep, key: ep[key][:-1]}  # 'action' gives the rows: then 'reward' is named
    deep = {**ep, key: ep[key][:, None]}
    for bad, named in ((short, "reward" if key == "action" else key), (deep, key)):
        with pytest.raises(replay.EpisodeError, match=f"<episode>: key '{named}' has shape"):
            replay.validate(bad)
    if key != "image":  # an episode without images is checked on: its states included
        ep.pop("image")
        with pytest.raises(replay.EpisodeError, match=f"key '{key}' has shape"):
            replay.validate({**ep, key: ep[key][:, None]})


@pytest.mark.parametrize("key", ["action", "reward", "state"])
def test_integer_actions_rewards_or_states_are_refused(key):
    ep = fake_episode()
    with pytest.raises(replay.EpisodeError, match=f"<episode>: '{key}' must be floating point, "
                                                  "got int64"):
        replay.validate({**ep, key: ep[key].astype(np.int64)})


def test_random_chunks_are_in_samples_format():
    state = replay.random_chunks(2, 3, (5,), 4)
    assert {k: (v.shape, v.dtype) for k, v in state.items()} == {
        "state": ((2, 3, 5), np.float32), "action": ((2, 3, 4), np.float32),
        "reward": ((2, 3), np.float32), "is_first": ((2, 3), bool)}
    assert not state["is_first"].any() and np.abs(state["action"]).max() <= 1
    image = replay.random_chunks(2, 3, (8, 8, 3), 4, seed=1)["image"]
    assert image.dtype == np.uint8 and image.shape == (2, 3, 8, 8, 3)
    assert image.min() == 0 and image.max() == 255  # every byte value can occur


def test_vd4rl_style_column_rewards_load(tmp_path):
    ep = fake_episode()
    ep["reward"], ep["action"] = ep["reward"][:, None], ep["action"].astype(np.float64)
    ep.pop("state")
    np.savez_compressed(tmp_path / "v.npz", **ep)
    back = replay.load_episode(tmp_path / "v.npz")
    assert back["reward"].shape == (11,) and back["action"].dtype == np.float32


def test_loading_makes_column_rewards_flat_floats_float32_and_flags_bool(tmp_path):
    ep = fake_episode(image=False)
    wide = {k: ep[k].astype(np.float64) for k in ("action", "reward", "discount", "state")}
    wide["dense_reward"] = wide["sparse_reward"] = wide["reward"]
    ep.update(wide, reward=wide["reward"][:, None], discount=wide["discount"][:, None],
              **{k: ep[k].astype(np.int64) for k in ("is_first", "is_last", "is_terminal")})
    np.savez_compressed(tmp_path / "v.npz", **ep)
    back = replay.load_episode(tmp_path / "v.npz")
    for k in ("action", "reward", "discount", "state", "dense_reward", "sparse_reward"):
        assert back[k].dtype == np.float32, k
        np.testing.assert_array_equal(back[k], np.squeeze(ep[k]).astype(np.float32))
    assert back["reward"].shape == back["discount"].shape == (11,)
    for k in ("is_first", "is_last", "is_terminal"):
        assert back[k].dtype == bool and (back[k] == ep[k]).all(), k
    ep["reward"] = np.stack([wide["reward"]] * 2, 1)  # two columns: not V-D4RL's, refused
    np.savez_compressed(tmp_path / "two.npz", **ep)
    with pytest.raises(replay.EpisodeError, match="'reward' has shape"):
        replay.load_episode(tmp_path / "two.npz")


def test_loading_named_keys_a_file_lacks_a_missing_file_or_a_folder_is_an_episode_error(
        tmp_path):
    replay.save_episode(tmp_path / "e.npz", fake_episode())
    assert set(replay.load_episode(tmp_path / "e.npz", keys=("state",))) == {
        "state", *replay.REQUIRED}  # the keys asked for, and those every episode has
    with pytest.raises(replay.EpisodeError, match=r"e.npz: missing key\(s\) \['sparse_reward'\]"):
        replay.load_episode(tmp_path / "e.npz", keys=("state", "sparse_reward"))
    for path in (tmp_path / "none.npz", tmp_path):
        with pytest.raises(replay.EpisodeError, match="not a readable .npz episode"):
            replay.load_episode(path)


def test_an_episode_is_written_through_a_temporary_file_beside_it(tmp_path, monkeypatch):
    # os.replace is atomic only within one file system: the temporary file sits in the folder
    moves, real = [], replay.os.replace
    monkeypatch.setattr(replay.os, "replace", lambda a, b: moves.append((a, b)) or real(a, b))
    replay.save_episode(tmp_path / "ep.npz", fake_episode())
    (tmp, dst), = moves
    assert Path(tmp).parent == tmp_path and Path(tmp).name.startswith("ep.npz")
    assert tmp.endswith(".tmp") and Path(dst) == tmp_path / "ep.npz"


def test_episode_from_rows_time_indexing():
    rows = [{"state": np.full(3, t, np.float32), "reward": np.float32(t), "discount": 1.0,
             "is_first": t == 0, "is_last": t == 2, "is_terminal": False} for t in range(3)]
    ep = replay.episode_from_rows(rows, [[0.5], [-0.5]])
    np.testing.assert_array_equal(ep["action"][:, 0], [0.0, 0.5, -0.5])  # row t+1 holds a_t
    np.testing.assert_array_equal(ep["reward"], [0, 1, 2])
    assert replay.episode_from_rows(rows, np.array([[0.5], [-0.5]]))["action"].dtype == \
        np.float32  # float64 actions (numpy's default) are stored as float32


@pytest.mark.parametrize("on_disk", [False, True])
def test_chunks_shapes_dtypes_and_never_cross_episodes(tmp_path, on_disk):
    eps = [fake_episode(T=T, seed=i, offset=1000 * i) for i, T in enumerate([9, 4, 30])]
    if on_disk:
        for i, ep in enumerate(eps):
            replay.save_episode(tmp_path / f"{i}.npz", ep)
        data = replay.EpisodeDataset(tmp_path, cache_bytes=1)  # cache of one episode
    else:
        data = replay.EpisodeDataset()
        for ep in eps:
            data.add(ep)
    assert len(data) == 3 and data.steps == 9 + 4 + 30
    batch = data.sample(64, 8, np.random.default_rng(0))
    assert batch["image"].shape == (64, 8, 64, 64, 3) and batch["image"].dtype == np.uint8
    assert batch["action"].shape == (64, 8, 2) and batch["reward"].shape == (64, 8)
    r = batch["reward"]
    assert np.all(np.diff(r, axis=1) == 1)  # consecutive rows of one episode
    assert np.all(r // 1000 != 1)  # the 5-row episode is too short for L=8
    starts = {int(x) for x in r[:, 0]}
    assert len(starts) > 5  # many different chunk starts are drawn


def test_disk_dataset_needs_long_enough_episode(tmp_path):
    replay.save_episode(tmp_path / "0.npz", fake_episode(T=3))
    data = replay.EpisodeDataset(tmp_path)
    with pytest.raises(ValueError, match=r"length 50 \(longest has 4\)"):
        data.sample(2, 50, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"length 2 \(longest has 0\)"):
        replay.EpisodeDataset().sample(2, 2, np.random.default_rng(0))


def test_an_alias_reads_a_key_of_the_file_under_the_datasets_name(tmp_path):
    ep = fake_episode(image=False)
    ep["sparse_reward"] = (ep["reward"] > 4).astype(np.float32)
    replay.save_episode(tmp_path / "0.npz", ep)
    data = replay.EpisodeDataset(tmp_path, keys=("state", "reward"),
                                 aliases={"reward": "sparse_reward"})
    assert set(data.episode(0)) == {"state", "reward"}
    np.testing.assert_array_equal(data.episode(0)["reward"], ep["sparse_reward"])
    np.testing.assert_array_equal(data.episode(0)["state"], ep["state"])


def test_moments_pool_every_row_of_every_dataset():
    rng = np.random.default_rng(0)
    a, b = replay.EpisodeDataset(keys=("state",)), replay.EpisodeDataset(keys=("state",))
    rows = []
    for data, n in ((a, 2), (b, 1)):
        for _ in range(n):
            ep = {"state": rng.normal(3.0, 0.5, size=(7, 4)).astype(np.float32),  # std < 1
                  "action": np.zeros((7, 1), np.float32), "reward": np.zeros(7, np.float32),
                  "discount": np.ones(7, np.float32), "is_first": np.eye(7)[0] > 0,
                  "is_last": np.eye(7)[-1] > 0, "is_terminal": np.zeros(7, bool)}
            data.add(ep)
            rows.append(ep["state"])
    mean, std = replay.moments([a, b], "state")
    np.testing.assert_allclose(mean, np.concatenate(rows).mean(0), rtol=1e-6)
    np.testing.assert_allclose(std, np.concatenate(rows).std(0), rtol=1e-5)
    far = replay.EpisodeDataset(keys=("state",))  # float64 sums: a std of 0.01 around 1e4
    far.add({**ep, "state": (1e4 + 0.01 * np.array([[1.0], [-1.0]] * 3 + [[0.0]])).astype(
        np.float32) * np.ones(4, np.float32)})
    x = far.episode(0)["state"].astype(np.float64)
    np.testing.assert_allclose(replay.moments([far], "state")[1], x.std(0), rtol=1e-3)
    with pytest.raises(ValueError, match="no 'state' rows"):
        replay.moments([replay.EpisodeDataset(keys=("state",))], "state")


def test_chunks_may_begin_before_an_episode_with_its_first_row_marked():
    data = replay.EpisodeDataset(keys=("reward",))
    data.add(fake_episode(T=9))  # 10 rows, reward = row index
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(200):
        b = data.sample(1, 6, rng, before=3)
        r, first = b["reward"][0], b["is_first"][0]
        s = int(r[-1]) - 5  # the chunk's start row (negative: before the episode)
        seen.add(s)
        if s < 0:  # padding repeats row 0, and row 0 is marked where it truly sits
            assert list(r) == [0] * (-s) + list(range(6 + s)) and first.tolist() == \
                [i == -s for i in range(6)]
        else:
            assert list(r) == list(range(s, s + 6)) and first.tolist() == [s == 0] + [False] * 5
    assert seen == set(range(-3, 5))  # every start from 3 rows ahead to the last chunk


def test_chunks_without_before_stay_inside_episodes():
    data = replay.EpisodeDataset(keys=("reward",))
    data.add(fake_episode(T=9))
    b = data.sample(50, 6, np.random.default_rng(0))
    assert (b["reward"][:, 0] == np.arange(5)[:, None]).any(0).all()
    assert (b["is_first"][:, 1:] == False).all()  # noqa: E712


def test_a_file_that_is_no_npz_archive_is_called_not_an_episode(tmp_path):
    bad = tmp_path / "000000.npz"
    bad.write_bytes(b"\x80\x04garbage")  # what numpy would take for pickled data
    with pytest.raises(replay.EpisodeError, match="not an episode"):
        replay.load_episode(bad)


def test_episode_files_get_the_usual_permissions(tmp_path):
    import os
    path = replay.save_episode(tmp_path / "000000.npz", fake_episode())
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_start_weight_makes_the_earliest_chunk_that_many_times_as_likely():
    data = replay.EpisodeDataset(keys=("reward",))
    data.add(fake_episode(T=9))  # 10 rows; L = 6, before = 3: starts -3 ... 4, eight of them
    rng = np.random.default_rng(0)
    starts = [int(data.sample(1, 6, rng, before=3, start_weight=5.0)["reward"][0, -1]) - 5
              for _ in range(6000)]
    counts = np.bincount(np.array(starts) + 3, minlength=8) / len(starts)
    # weights 5, 1, 1, ..., 1 over the 8 starts: 5/12 for -3, 1/12 for each other
    np.testing.assert_allclose(counts, [5 / 12] + [1 / 12] * 7, atol=0.015)
    # by default uniform, by the same draws as before start weights: one integer in [0, 8)
    rng, reference = np.random.default_rng(1), np.random.default_rng(1)
    starts = [int(data.sample(1, 6, rng, before=3)["reward"][0, -1]) - 5 for _ in range(50)]
    expected = []
    for _ in range(50):
        reference.choice(1, size=1, p=[1.0])  # the episode: the only one
        expected.append(int(reference.integers(0, 8)) - 3)
    assert starts == expected


def test_an_episode_records_where_it_comes_from_and_keeps_it_on_disk(tmp_path):
    rows = [{"state": np.zeros(3, np.float32), "reward": np.float32(0), "discount": 1.0,
             "is_first": t == 0, "is_last": t == 1, "is_terminal": False} for t in range(2)]
    ep = replay.episode_from_rows(rows, [[0.5]], task="walker_walk", action_repeat=2)
    assert replay.meta(ep) == {"task": "walker_walk", "action_repeat": 2}  # 2 rows: valid
    assert replay.meta(replay.episode_from_rows(rows, [[0.5]])) == {}
    replay.save_episode(tmp_path / "ep.npz", ep)
    back = replay.load_episode(tmp_path / "ep.npz", keys=("reward",))  # meta comes along
    assert replay.meta(back) == {"task": "walker_walk", "action_repeat": 2}
    assert "state" not in back


def test_an_episode_file_with_pickled_objects_is_refused(tmp_path):
    ep = fake_episode(image=False)
    ep["extra"] = np.array([{"a": 1}], dtype=object)  # loading it would unpickle
    np.savez(tmp_path / "p.npz", **ep)
    with pytest.raises(replay.EpisodeError, match="not a readable"):
        replay.load_episode(tmp_path / "p.npz")


def test_an_episode_of_exactly_the_chunk_length_is_drawn():
    data = replay.EpisodeDataset(keys=("reward",))
    data.add(fake_episode(T=5))  # 6 rows
    np.testing.assert_array_equal(data.sample(2, 6, np.random.default_rng(0))["reward"],
                                  [np.arange(6)] * 2)


def test_with_a_start_weight_an_episode_too_short_for_a_chunk_is_never_drawn():
    data = replay.EpisodeDataset(keys=("reward",))
    data.add(fake_episode(T=3, offset=1000))  # 4 rows: no chunk of 6
    data.add(fake_episode(T=9))
    b = data.sample(200, 6, np.random.default_rng(0), before=3, start_weight=5.0)
    assert (b["reward"] < 1000).all()


def test_the_disk_cache_holds_what_its_bytes_allow_and_serves_from_memory(tmp_path,
                                                                          monkeypatch):
    eps = [fake_episode(T=9, seed=i, image=False) for i in range(4)]
    for i, ep in enumerate(eps):
        replay.save_episode(tmp_path / f"{i}.npz", ep)
    keys = ("state", "action", "reward")
    size = sum(eps[0][k].nbytes for k in keys)  # every episode's the same
    data = replay.EpisodeDataset(tmp_path, keys=keys, cache_bytes=2 * size, limit=3)
    assert len(data) == 3  # limit: the first 3 files
    loads = []
    real = replay.load_episode
    monkeypatch.setattr(replay, "load_episode", lambda *a, **k: loads.append(a[0]) or real(*a, **k))
    for i in (0, 1, 0, 2, 0):  # 0 stays the most recent; 1 goes when 2 comes
        data.episode(i)
    assert [p.name for p in loads] == ["0.npz", "1.npz", "2.npz"]
    assert list(data._cache) == [2, 0] and data._cached_bytes == 2 * size
    data.add(eps[3], tmp_path / "3.npz")  # written, and kept in the cache as the newest
    np.testing.assert_array_equal(data.episode(3)["state"], eps[3]["state"])
    assert len(loads) == 3 and list(data._cache) == [0, 3]
    data.episode(1), data.episode(2)  # 3 leaves the cache, and is read back from its file
    np.testing.assert_array_equal(data.episode(3)["state"], eps[3]["state"])
    assert [p.name for p in loads[3:]] == ["1.npz", "2.npz", "3.npz"]
    one = replay.EpisodeDataset(tmp_path, keys=keys, cache_bytes=1)  # below one episode
    for i in range(4):
        one.episode(i)
    assert list(one._cache) == [3]  # the newest stays, however small the bound


def test_an_episode_without_observations_is_refused_on_adding():
    ep = fake_episode()
    ep.pop("image"), ep.pop("state")
    with pytest.raises(replay.EpisodeError, match="neither"):
        replay.EpisodeDataset(keys=("reward",)).add(ep)
