"""config.py alone: the defaults that depend on other fields, the --tiny preset, every check's
bounds and message, the datasets of each mode, old saved configs, and the generated flags.
(tests/test_train.py checks that train.py turns these errors into one-line CLI errors.)"""
import argparse

import pytest

import config
from baselines import BaselineConfig
from config import MODES, Config


def test_batch_size_defaults_to_appendix_a_per_mode():
    # Appendix A: B=25 from each of D_E and D_A for imitation_rl, B=50 from one dataset otherwise
    assert Config().resolved().batch_size == 25
    for mode in MODES[1:]:
        assert Config(mode=mode).resolved().batch_size == 50
    assert Config(mode="rl_only", batch_size=7).resolved().batch_size == 7
    assert BaselineConfig().resolved().batch_size == 50  # the baselines' B, whatever the mode


def test_start_chunk_weight_defaults_to_the_loss_rows_of_a_chunk():
    # NOTES decision 21: the earliest chunk of an episode weighs L - burn_in, so row 0 enters as
    # many losses as a mid-episode row; without episode starts there is no such chunk: uniform
    assert Config().resolved().start_chunk_weight == 50 - 20
    assert Config(chunk_length=40, burn_in=10).resolved().start_chunk_weight == 30
    assert Config(episode_starts=False).resolved().start_chunk_weight == 1
    assert Config(start_chunk_weight=2.5).resolved().start_chunk_weight == 2.5
    assert Config(episode_starts=False, start_chunk_weight=4.0).resolved().start_chunk_weight == 4


def test_tiny_sets_only_the_fields_left_at_their_default_and_not_given():
    tiny = Config(tiny=True).resolved()
    assert {k: getattr(tiny, k) for k in config.TINY} == config.TINY
    assert Config().resolved().episodes == 500  # without --tiny the preset is not applied
    kept = Config(tiny=True, episodes=7, hidden_size=32).resolved()  # set, though not given
    assert (kept.episodes, kept.hidden_size, kept.deter_size) == (7, 32, 16)
    at_default = Config(tiny=True).resolved(given={"episodes"})  # given at its default value
    assert (at_default.episodes, at_default.collect_interval) == (500, 2)
    base = BaselineConfig(tiny=True).resolved(given={"candidates"})
    assert (base.candidates, base.top_candidates, base.planning_horizon) == (1000, 4, 3)


def test_each_allowed_choice_passes_and_a_wrong_one_names_them_all():
    for name, allowed in (("obs", ("pixels", "state")), ("mode", MODES),
                          ("expert", ("optimal", "suboptimal")),
                          ("device", ("auto", "cpu", "cuda"))):
        for value in allowed:
            assert getattr(Config(**{name: value}).resolved(), name) == value
        with pytest.raises(ValueError) as e:
            Config(**{name: "x"}).resolved()
        assert str(e.value) == f"--{name} 'x' is not one of {', '.join(allowed)}"


@pytest.mark.parametrize("burn_in,ok", [(0, True), (6, True), (7, False), (-1, False)])
def test_burn_in_leaves_three_loss_rows(burn_in, ok):
    cfg = Config(chunk_length=9, burn_in=burn_in)
    if ok:
        assert cfg.resolved().burn_in == burn_in
        return
    with pytest.raises(ValueError) as e:
        cfg.resolved()
    assert str(e.value) == (f"--burn-in {burn_in} must be >= 0 and leave at least 3 rows of the "
                            "--chunk-length 9 for the losses")


def test_start_chunk_weight_may_be_below_one_but_must_be_positive():
    assert Config(start_chunk_weight=0.5).resolved().start_chunk_weight == 0.5
    with pytest.raises(ValueError) as e:
        Config(start_chunk_weight=0.0).resolved()
    assert str(e.value) == ("--start-chunk-weight 0.0 must be > 0 (1: every chunk start equally "
                            "likely)")


@pytest.mark.parametrize("name", ["episodes", "collect_interval", "batch_size", "eval_every",
                                  "checkpoint_every", "eval_episodes", "deter_size", "stoch_size",
                                  "hidden_size", "cnn_depth", "embed_size", "threads",
                                  "action_repeat", "max_episode_steps"])
def test_counts_must_be_at_least_one(name):
    value = 8 if name == "action_repeat" else 60  # R = 60: 17 steps, too short for a chunk
    assert getattr(Config(**{name: value}).resolved(), name) == value
    with pytest.raises(ValueError) as e:
        Config(**{name: 0}).resolved()
    assert str(e.value) == f"{config.flag(name)} must be >= 1"


# (field, values allowed, values refused): the bounds of config.RANGES, each side of them
BOUNDS = [("lr", [1e-9], [0.0, -1.0]), ("grad_clip", [1e-9], [0.0]),
          ("gamma", [0.0, 1.0], [-0.01, 1.01]), ("target_rate", [0.0, 1.0], [-0.01, 1.01]),
          ("expl_noise", [0.0], [-0.01]), ("free_nats", [0.0], [-0.01]),
          ("policy_kl_floor", [0.0], [-0.01]), ("reward_scale", [0.0], [-0.01]),
          ("policy_prior_scale", [0.0], [-0.01]), ("pretrain_episodes", [0], [-1]),
          ("min_std", [0.0], [-0.01]), ("obs_std", [1e-9], [0.0]), ("reward_std", [1e-9], [0.0]),
          ("action_std", [1e-9], [0.0]), ("seed", [0, 2**32 - 1 - 10_000], [-1, 2**32 - 10_000])]


@pytest.mark.parametrize("name,allowed,refused", BOUNDS)
def test_each_range_holds_its_bound_and_names_it(name, allowed, refused):
    assert [n for n, _, _ in config.RANGES] == [n for n, _, _ in BOUNDS]
    what = {n: w for n, _, w in config.RANGES}[name]
    for value in allowed:
        assert getattr(Config(**{name: value}).resolved(), name) == value
    for value in refused:
        with pytest.raises(ValueError) as e:
            Config(**{name: value}).resolved()
        assert str(e.value) == f"{config.flag(name)} {value} must be {what}"


def test_an_episode_must_hold_a_chunk():
    assert Config(chunk_length=8, burn_in=2, max_episode_steps=7).resolved()  # 8 rows: one chunk
    with pytest.raises(ValueError) as e:
        Config(chunk_length=8, burn_in=2, max_episode_steps=6).resolved()
    assert str(e.value) == ("--max-episode-steps 6 gives episodes of 7 rows, fewer than "
                            "--chunk-length 8: raise it or lower --chunk-length")
    with pytest.raises(ValueError) as e:  # a cut longer than walker's own 500 steps cuts nothing
        Config(max_episode_steps=600, chunk_length=502).resolved()
    assert str(e.value).startswith("walker_walk's episodes at action repeat 2 have 501 rows")
    # without --max-episode-steps: the task's own length, 1000 simulator steps over R
    assert Config(task="walker_walk", chunk_length=501).resolved()  # 500 agent steps: 501 rows
    for task, given, repeat, rows in (("walker_walk", None, 2, 501), ("cheetah_run", None, 4, 251),
                                      ("walker_walk", 4, 4, 251)):
        with pytest.raises(ValueError) as e:
            Config(task=task, action_repeat=given, chunk_length=rows + 1).resolved()
        assert str(e.value) == (f"{task}'s episodes at action repeat {repeat} have {rows} "
                                f"rows (1000 simulator steps), fewer than --chunk-length "
                                f"{rows + 1}: lower --chunk-length")
    with pytest.raises(ValueError) as e:  # before a run records demonstrations for it
        Config(task="walker_fly").resolved()
    assert str(e.value).startswith("unknown task 'walker_fly'; valid tasks are: acrobot_swingup")


def test_only_the_replays_of_the_first_update_need_episodes():
    """config.phase_of at episode 0 decides which of --expert-episodes, --seed-episodes may be 0."""
    for mode, name in (("imitation_only", "seed_episodes"), ("rl_only", "expert_episodes"),
                       ("imitation_pretrained_rl", "seed_episodes")):
        assert getattr(Config(mode=mode, **{name: 0}).resolved(), name) == 0
    # pretraining for 1 episode: the first update (episode 0) still reads only D_E
    assert Config(mode="imitation_pretrained_rl", pretrain_episodes=1,
                  seed_episodes=0).resolved().seed_episodes == 0
    for kw, message in (
            (dict(mode="imitation_pretrained_rl", pretrain_episodes=0, seed_episodes=0),
             "--seed-episodes 0: --mode imitation_pretrained_rl draws chunks of D_A from its "
             "first update on, so give at least 1"),
            (dict(expert_episodes=0),
             "--expert-episodes 0: --mode imitation_rl draws chunks of D_E from its first "
             "update on, so give at least 1"),
            (dict(mode="imitation_only", seed_episodes=-1), "--seed-episodes -1 must be >= 0")):
        with pytest.raises(ValueError) as e:
            Config(**kw).resolved()
        assert str(e.value) == message


def test_each_mode_trains_on_its_datasets_pretraining_switching_at_its_episode():
    assert [config.phase_of(m, 0, 3) for m in MODES] == [
        {"expert", "agent"}, {"expert"}, {"agent"}, {"expert"}]
    assert [config.phase_of("imitation_pretrained_rl", e, 3) for e in (2, 3, 9)] == [
        {"expert"}, {"agent"}, {"agent"}]
    assert [config.phase_of(m, 9, 3) for m in ("imitation_rl", "rl_only", "imitation_only")] \
        == [{"expert", "agent"}, {"agent"}, {"expert"}]


def test_a_saved_config_reads_fields_it_predates_as_the_run_began():
    old = config.saved_config({"task": "cheetah_run", "policy_kl_at_filtered": True, "gone": 1})
    assert old == {"task": "cheetah_run", "policy_kl_at_filtered": True,  # saved: as saved
                   "episode_starts": False, "start_chunk_weight": 1.0}    # missing: BEFORE
    assert config.saved_config({}, BaselineConfig) == {**config.BEFORE}   # compile is its field


def test_a_flags_value_is_the_word_after_it_also_as_the_next_to_last_word():
    assert config.value_index(["--threads", "2"], "--threads") == 1
    assert config.value_index(["--threads"], "--threads") is None


def test_flags_are_generated_from_the_fields_with_their_help_and_types():
    parser = config.add_arguments(argparse.ArgumentParser())
    helptext = parser.format_help()
    words = " ".join(helptext.split())
    assert "discount factor (paper 0.99) (default: 0.99)" in words
    assert "sparse rewards, Sec. 4.2: simulator-step rewards below 0.5 become 0 (default: False)" \
        in words
    assert "--sparse, --no-sparse" in helptext
    assert "default: None" not in words  # each None's help says what decides it instead
    assert ("B, chunks per dataset; default 25 for imitation_rl, 50 for the other modes (paper) "
            "--chunk-length") in words
    args = parser.parse_args(["--sparse", "--threads", "2", "--lr", "0.5", "--no-video"])
    cfg = config.from_args(args)
    assert (cfg.sparse, cfg.threads, cfg.lr, cfg.video, cfg.gamma) == (True, 2, 0.5, False, 0.99)
    assert cfg == Config(sparse=True, threads=2, lr=0.5, video=False)
    assert config.from_args(parser.parse_args([])) == Config()


def test_given_flags_names_the_flags_and_leaves_the_parser_as_it_was():
    parser = config.add_arguments(argparse.ArgumentParser())
    assert config.given_flags(parser, ["--seed", "0", "--no-sparse"]) == {"seed", "sparse"}
    assert config.given_flags(parser, []) == set()
    assert config.from_args(parser.parse_args([])) == Config()  # its defaults still there
