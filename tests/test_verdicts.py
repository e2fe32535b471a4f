"""verdicts.py: each claim of Sec. 4.1-4.4 checked on final test returns."""
import re

import pytest

import experiments
import plot
import verdicts
from helpers import evaluations, write_record

SUMMARIES = experiments.experiment_names()  # each has its results/NAME.{md,csv,png}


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
    lines, _ = verdicts.verdicts("planner",
                                 {"cheetah_run": {"planet_cpu": [90], "planet_paper": [100]},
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


def test_dense_claims_per_task():
    lines, numbers = verdicts.verdicts("dense", {
        "cheetah_run": {"fenet": [810], "planet": [600], "planet_demos": [900]},
        "quadruped_walk": {"fenet": [500], "planet": [520], "planet_demos": [300]},
        "walker_walk": {"fenet": [900], "planet": [700], "planet_demos": [650]}})
    assert lines == ["- supported: cheetah_run: PlaNet with demonstrations above PlaNet",
                     "- supported: cheetah_run: FENet within 10% of the best",  # 810 >= 0.9 x 900
                     "- not supported: quadruped_walk: PlaNet with demonstrations above PlaNet",
                     "- not supported: quadruped_walk: FENet best",
                     "- not supported: walker_walk: PlaNet with demonstrations above PlaNet"]
    assert numbers == ("cheetah_run: fenet 810 (810), planet 600 (600), planet_demos 900 (900); "
                       "quadruped_walk: fenet 500 (500), planet 520 (520), planet_demos 300 "
                       "(300); walker_walk: fenet 900 (900), planet 700 (700), planet_demos 650 "
                       "(650)")
    lines, _ = verdicts.verdicts("dense", {
        "cheetah_run": {"fenet": [809], "planet": [600], "planet_demos": [900]},
        "quadruped_walk": {"fenet": [600], "planet": [520], "planet_demos": [300]}})
    assert lines[1] == "- not supported: cheetah_run: FENet within 10% of the best"
    assert lines[3] == "- supported: quadruped_walk: FENet best"


def test_dense_claims_name_a_tie_with_the_runner_up_or_the_bar():
    lines, _ = verdicts.verdicts("dense", {
        "cheetah_run": {"fenet": [790, 830], "planet": [600], "planet_demos": [900]},
        "quadruped_walk": {"fenet": [560, 600], "planet": [520, 590], "planet_demos": [300]}})
    # fenet's mean 810 against the bar 0.9 x 900; fenet 580 against planet's 555 (std 49)
    assert lines[1] == ("- supported: cheetah_run: FENet within 10% of the best (fenet - 810 = 0, "
                        "within the seeds' spread, std 28)")
    assert lines[3] == ("- supported: quadruped_walk: FENet best (fenet - planet = 25, within the "
                        "seeds' spread, std 49)")
    lines, _ = verdicts.verdicts("dense", {  # ahead by more than the spread: no note
        "quadruped_walk": {"fenet": [700, 710], "planet": [520, 530], "planet_demos": [300]}})
    assert lines[1] == "- supported: quadruped_walk: FENet best"


def test_a_claim_about_an_agent_without_runs_is_not_supported():
    lines, _ = verdicts.verdicts("dense", {"quadruped_walk": {"fenet": [500]},
                                           "walker_walk": {"planet": [-10]},
                                           "cheetah_run": {"planet": [-10]}})
    assert lines == ["- not supported: cheetah_run: PlaNet with demonstrations above PlaNet",
                     "- not supported: cheetah_run: FENet within 10% of the best",
                     "- not supported: quadruped_walk: PlaNet with demonstrations above PlaNet",
                     "- supported: quadruped_walk: FENet best",  # alone: no runner-up to name
                     "- not supported: walker_walk: PlaNet with demonstrations above PlaNet"]
    lines, _ = verdicts.verdicts("suboptimal", {"cheetah_run": {"bc_rnn": [-10 ** 4],
                                                               "bc_rnn_decoder": [-10 ** 4]}})
    assert lines[0].startswith("- not supported: cheetah_run: FENet above")
    lines, _ = verdicts.verdicts("sparse", {"cheetah_run": {"fenet": [400]}})
    assert lines[1:] == ["- not supported: cheetah_run: PlaNet gets no reward (< 1)",
                         "- not supported: cheetah_run: PlaNet with demonstrations gets no "
                         "reward (< 1)"]
    lines, _ = verdicts.verdicts("suboptimal", {"cheetah_run": {"bc_rnn": [0]}})
    assert [x.split(": ", 1)[0] for x in lines] == ["- not supported", "- supported",
                                                    "- not supported"]
    lines, _ = verdicts.verdicts("planner", {"walker_walk": {"planet_cpu": [100]}})
    assert lines == ["- not supported: walker_walk: PlaNet with the cpu planner within 20% of "
                     "the paper's planner"]


def test_each_bound_of_a_claim_is_where_the_paper_puts_it():
    lines, _ = verdicts.verdicts("sparse", {"cheetah_run": {
        "fenet": [400], "planet": [0.99], "planet_demos": [1.0]}})
    assert lines[1:] == ["- supported: cheetah_run: PlaNet gets no reward (< 1)",
                         "- not supported: cheetah_run: PlaNet with demonstrations gets no "
                         "reward (< 1)"]
    lines, _ = verdicts.verdicts("sparse", {"cheetah_run": {
        "fenet": [400], "planet": [1.0], "planet_demos": [0.5]}})
    assert lines[1:] == ["- not supported: cheetah_run: PlaNet gets no reward (< 1)",
                         "- supported: cheetah_run: PlaNet with demonstrations gets no "
                         "reward (< 1)"]
    lines, _ = verdicts.verdicts("dense", {"walker_walk": {"planet": [300], "planet_demos": [300],
                                                           "fenet": [0]}})
    assert lines == ["- not supported: walker_walk: PlaNet with demonstrations above PlaNet"]
    expert = verdicts.plot.expert_return("cheetah_run", "suboptimal")
    lines, _ = verdicts.verdicts("suboptimal", {"cheetah_run": {
        "fenet": [expert], "bc_rnn": [expert], "bc_rnn_decoder": [expert + 1]}})
    assert [x.split(": ", 1)[0] for x in lines] == ["- not supported", "- supported",
                                                    "- not supported"]
    lines, _ = verdicts.verdicts("planner", {"walker_walk": {
        "planet_cpu": [40], "planet_fast": [39], "planet_paper": [50], "planet": [0]}})
    assert lines == ["- supported: walker_walk: PlaNet with the cpu planner within 20% of the "
                     "paper's planner",  # |40 - 50| = 0.2 x 50 exactly
                     "- not supported: walker_walk: PlaNet with the fast planner within 20% of "
                     "the paper's planner"]


def test_ties_by_the_larger_spread_with_one_seed_a_spread_of_zero():
    # one seed against three: the three's std decides; a gap equal to it is not within it
    lines, _ = verdicts.verdicts("sparse", {"walker_walk": {
        "fenet": [15], "planet": [0, 10, 20], "planet_demos": [-5]}})
    assert lines == ["- supported: walker_walk: FENet above PlaNet and PlaNet with "
                     "demonstrations (fenet - planet = 5, within the seeds' spread, std 10)"]
    lines, _ = verdicts.verdicts("sparse", {"walker_walk": {
        "fenet": [20], "planet": [0, 10, 20], "planet_demos": [-5]}})
    assert lines == ["- supported: walker_walk: FENet above PlaNet and PlaNet with "
                     "demonstrations"]  # gap 10 = std 10
    lines, _ = verdicts.verdicts("sparse", {"walker_walk": {  # one seed each: no spread at all
        "fenet": [2.0], "planet": [1.5], "planet_demos": [-5]}})
    assert lines == ["- supported: walker_walk: FENet above PlaNet and PlaNet with "
                     "demonstrations"]


def test_the_cheetah_ablation_names_both_gaps_of_its_order():
    lines, _ = verdicts.verdicts("ablation", {"cheetah_run": {
        "fenet_imitation_only": [600, 640], "fenet": [590, 630], "fenet_rl_only": [580, 620],
        "fenet_imitation_pretrained_rl": [570, 610]}})
    assert lines == ["- supported: cheetah_run: imitation only best, imitation RL second "
                     "(fenet_imitation_only - fenet = 10, within the seeds' spread, std 28; "
                     "fenet - fenet_rl_only = 10, within the seeds' spread, std 28)"]


def test_ablation_on_walker_and_a_dense_tie_name_their_sides():
    lines, _ = verdicts.verdicts("ablation", {"walker_walk": {
        "fenet": [950, 960], "fenet_imitation_only": [900, 910], "fenet_rl_only": [5, 6]}})
    assert lines == ["- supported: walker_walk: imitation RL best"]  # ahead by more than std 7
    lines, _ = verdicts.verdicts("ablation", {"walker_walk": {
        "fenet": [950, 990], "fenet_imitation_only": [940, 950], "fenet_rl_only": [5, 6]}})
    assert lines == ["- supported: walker_walk: imitation RL best (fenet - fenet_imitation_only "
                     "= 25, within the seeds' spread, std 28)"]
    lines, _ = verdicts.verdicts("dense", {"walker_walk": {
        "planet_demos": [300, 340], "planet": [310], "fenet": [0]}})
    assert lines == ["- supported: walker_walk: PlaNet with demonstrations above PlaNet "
                     "(planet_demos - planet = 10, within the seeds' spread, std 28)"]


class Record:
    """A finished run as verdicts reads it: a sweep's record (config and metrics in one JSON)."""

    def __init__(self, folder, agent, task, seed, returns, mode="imitation_rl", episodes=None):
        self.agent, self.task = agent, task
        self.episodes = 10 * len(returns) if episodes is None else episodes  # asked for
        cfg = {"task": task, "seed": seed, "mode": mode}
        if agent != "fenet":
            cfg["agent"] = agent
        self.rows = evaluations(returns)  # an episode without a test, then the tests
        self.path = write_record(folder / f"{agent}_{task}_s{seed}.json", cfg, self.rows)

    def metrics(self):
        return self.rows

    def results(self):
        return self.path


def test_final_returns_are_each_runs_last_test_by_task_and_agent(tmp_path):
    runs = [Record(tmp_path, "fenet", "walker_walk", 0, [10, 700]),
            Record(tmp_path, "fenet", "walker_walk", 1, [20, 650, 720]),
            Record(tmp_path, "planet", "walker_walk", 0, [5]),
            Record(tmp_path, "planet", "cheetah_run", 0, []),  # no test yet: not counted
            Record(tmp_path, "planet_demos", "cheetah_run", 0, [30])]
    assert verdicts.final_returns(runs) == {"walker_walk": {"fenet": [700, 720], "planet": [5]},
                                            "cheetah_run": {"planet_demos": [30]}}
    assert verdicts.final_returns([]) == {}
    # a sweep asking for 20 episodes of a run that went on to 30 reads its test at 20
    longer = Record(tmp_path, "planet", "walker_walk", 1, [10, 700, 900], episodes=20)
    assert verdicts.final_returns([longer]) == {"walker_walk": {"planet": [700]}}


def test_summarise_writes_the_curves_and_the_claims_of_an_experiment(tmp_path, monkeypatch):
    monkeypatch.setattr(verdicts.time, "strftime", lambda f: "2026-12-22" if f == "%Y-%m-%d" else f)
    runs = [Record(tmp_path, "fenet", "cheetah_run", s, [100, r]) for s, r in ((0, 400), (1, 420))]
    runs += [Record(tmp_path, "planet", "cheetah_run", 0, [0, 0.5]),
             Record(tmp_path, "planet_demos", "cheetah_run", 0, [50, 100])]
    spec = {"section": "4.2", "claim": "FENet learns from sparse rewards",
            "agents": ["fenet", "planet", "planet_demos"], "tasks": ["cheetah_run", "walker_walk"],
            "expert_line": "optimal"}
    drawn, real = [], verdicts.plot.plot
    monkeypatch.setattr(verdicts.plot, "plot", lambda *a, **k: drawn.append(k) or real(*a, **k))
    results = tmp_path / "sweeps" / "results"  # made with its parents
    md = verdicts.summarise("sparse", spec, runs, results, "_tiny")
    assert md == results / "sparse_tiny.md"
    assert drawn == [{"x": "episode", "expert": "optimal"}]  # the shipped expert's dotted line
    assert md.read_text().splitlines() == [
        "# sparse: Sec. 4.2", "", "Claim: FENet learns from sparse rewards.", "",
        "Runs: 4 (fenet, planet, planet_demos on cheetah_run, walker_walk); final test return, "
        "mean over seeds (each seed): cheetah_run: fenet 410 (400, 420), planet 0 (0), "
        "planet_demos 100 (100).", "",
        "- supported: cheetah_run: FENet above PlaNet and PlaNet with demonstrations",
        "- supported: cheetah_run: PlaNet gets no reward (< 1)",
        "- not supported: cheetah_run: PlaNet with demonstrations gets no reward (< 1)", "",
        "Written by `python sweep.py sparse --tiny` on 2026-12-22."]
    png = (results / "sparse_tiny.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    rows = (results / "sparse_tiny.csv").read_text().splitlines()
    assert rows[0] == "task,label,runs,episode,test_return_mean,test_return_std"
    assert "cheetah_run,FENet imitation rl,2,20,410.00,10.00" in rows  # x is the episode
    assert len(rows) == 1 + 3 * 2
    md = verdicts.summarise("sparse", spec, runs, results, "_pixels")
    assert md.read_text().splitlines()[-1] == ("Written by `python sweep.py sparse --obs pixels` "
                                               "on 2026-12-22.")
    assert verdicts.summarise("sparse", spec, runs, results).name == "sparse.md"
    md = verdicts.summarise("sparse", spec, runs, results, "", " --seeds 5 --episodes 40")
    assert md.read_text().splitlines()[-1] == ("Written by `python sweep.py sparse --seeds 5 "
                                               "--episodes 40` on 2026-12-22.")


@pytest.mark.parametrize("name", SUMMARIES)
def test_the_committed_results_are_what_the_committed_records_give(name, tmp_path):
    # results/NAME.{md,csv} (README's results table quotes them) against a summary written anew
    # from results/runs/ by this code: a record or a verdict changed without the other fails
    results, records = experiments.ROOT / "results", experiments.ROOT / "results" / "runs"

    committed = (results / f"{name}.md").read_text()
    # the seeds the summary was written with: the spec's, or those its command gave
    given = re.search(r"Written by `python sweep.py \w+(?: --seeds (\d+))?` on", committed)
    assert given, "the summary's last line names the command that wrote it"

    def runs_of(n, seeds=None):
        return experiments.expand(n, experiments.load_spec(n), tmp_path, seeds=seeds,
                                  records=records)
    seeds = given[1] and int(given[1])
    # the tasks it summarises: the spec's, or fewer where a task joined the spec since (sparse's
    # quadruped_walk, session 65: the summary is rewritten once that task's runs are done)
    tasks = re.search(r"^Runs: \d+ \(.* on ([\w, ]+)\);", committed, re.M)[1].split(", ")
    assert set(tasks) <= set(experiments.load_spec(name)["tasks"])
    everything = [r for n in experiments.experiment_names() for r in runs_of(n, seeds)]
    runs = experiments.share_twins(runs_of(name, seeds), everything)  # dense's serve the ablation
    runs = [r for r in runs if r.task in tasks]
    assert runs and all(r.done for r in runs)
    lines, numbers = verdicts.verdicts(name, verdicts.final_returns(runs))
    assert f"final test return, mean over seeds (each seed): {numbers}." in committed
    assert all(f"\n{line}\n" in committed for line in lines) and len(lines) >= 2
    plot.write_csv([r.results() for r in runs], tmp_path / "curves.csv", x="episode")
    assert (tmp_path / "curves.csv").read_text() == (results / f"{name}.csv").read_text()


@pytest.mark.parametrize("name", SUMMARIES)
def test_readme_quotes_each_seeds_final_return_of_the_committed_summary(name):
    # README's results row for results/NAME.md gives each agent's final test return per seed as
    # the summary does (e.g. "706, 696, 652, 606, 688"): a summary rewritten by a sweep (sparse
    # with quadruped_walk) fails here until README's row says the new numbers too
    results = experiments.ROOT / "results"
    runs = re.search(r"^Runs: .*$", (results / f"{name}.md").read_text(), re.M)[0]
    per_seed = re.findall(r"(\w+) -?\d+ \((-?\d+(?:, -?\d+)*)\)", runs)  # (agent, "s0, s1, ...")
    assert len(per_seed) >= 3
    readme = (experiments.ROOT / "README.md").read_text()
    link = f"[results/{name}.md](results/{name}.md)"
    row = [line for line in readme.splitlines() if link in line]
    assert len(row) == 1, f"one README row links results/{name}.md"
    missing = [f"{agent} ({seeds})" for agent, seeds in per_seed if seeds not in row[0]]
    assert not missing, f"README's {name} row lacks these per-seed returns: {missing}"
