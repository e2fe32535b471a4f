"""verdicts.py: each claim of Sec. 4.1-4.4 checked on final test returns."""
import verdicts


def test_verdicts_follow_the_papers_claims():
    lines, numbers = verdicts.verdicts("sparse", {
        "cheetah_run": {"fenet": [400, 420], "planet": [0, 0.5], "planet_demos": [100]},
        "walker_walk": {"fenet": [700], "planet": [20], "planet_demos": [800]}})
    assert lines == ["- supported: cheetah_run: FENet above PlaNet and PlaNet with demonstrations",
                     "- supported: cheetah_run: PlaNet gets no reward (< 1)",
                     "- not supported: cheetah_run: PlaNet with demonstrations gets no reward "
                     "(< 1)",
                     "- not supported: walker_walk: FENet above PlaNet and PlaNet with "
                     "demonstrations"]
    assert "cheetah_run: fenet 410 (400, 420), planet 0 (0, 0), planet_demos 100 (100)" in numbers
    lines, _ = verdicts.verdicts("ablation", {
        "cheetah_run": {"fenet": [500], "fenet_imitation_only": [600], "fenet_rl_only": [10]},
        "walker_walk": {"fenet": [900], "fenet_imitation_only": [950]}})
    assert lines == ["- supported: cheetah_run: imitation only best, imitation RL second",
                     "- not supported: walker_walk: imitation RL best"]
    lines, _ = verdicts.verdicts("planner", {"cheetah_run": {"planet_cpu": [90], "planet_paper": [100]},
                                          "walker_walk": {"planet_cpu": [50], "planet_paper": [100]}})
    assert lines == ["- supported: cheetah_run: PlaNet with the cpu planner within 20% of the "
                     "paper's planner",
                     "- not supported: walker_walk: PlaNet with the cpu planner within 20% of "
                     "the paper's planner"]
    # an order whose gap is smaller than the seeds' spread says so (std over seeds, ddof 1)
    lines, _ = verdicts.verdicts("ablation", {"walker_walk": {
        "fenet": [945, 911, 900], "fenet_imitation_only": [950, 940, 930], "fenet_rl_only": [5]}})
    assert lines == ["- not supported: walker_walk: imitation RL best (fenet - "
                     "fenet_imitation_only = -21, within the seeds' spread, std 23)"]
    lines, _ = verdicts.verdicts("suboptimal", {"cheetah_run": {
        "fenet": [292, 282, 277], "bc_rnn": [200, 210], "bc_rnn_decoder": [100]}})
    assert lines[0].endswith("expert's 289 (fenet - 289 = -5, within the seeds' spread, std 8)")
    assert lines[1:] == ["- supported: cheetah_run: bc_rnn not above the expert",
                         "- supported: cheetah_run: bc_rnn_decoder not above the expert"]
    lines, _ = verdicts.verdicts("suboptimal", {"cheetah_run": {"fenet": [10 ** 4],
                                                             "bc_rnn": [0], "bc_rnn_decoder": [0]}})
    assert all(x.startswith("- supported") for x in lines) and len(lines) == 3
