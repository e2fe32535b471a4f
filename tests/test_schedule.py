"""schedule.py: the evaluations and actions a run has left."""
import config as config_lib
import schedule


def test_actions_left_counts_collected_and_test_episodes():
    cfg = config_lib.Config(episodes=30, eval_every=10, eval_episodes=10)
    # evaluations after episodes 10, 20, 30; two test policies (FENet's posterior and prior)
    assert schedule.actions_left(cfg, 0, 500, 2) == (30 + 3 * 10 * 2) * 500
    assert schedule.actions_left(cfg, 25, 500, 1) == (5 + 1 * 10) * 500
    assert schedule.actions_left(cfg, 30, 500, 2) == 0
    short = config_lib.Config(episodes=25, eval_every=10, eval_episodes=3)
    assert schedule.actions_left(short, 0, 250, 1) == (25 + 3 * 3) * 250  # at 10, 20 and the last
