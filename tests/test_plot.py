"""plot.py on hand-written run folders and records: which paths are runs, how folders expand,
how runs group into labelled lines, the mean and band, the CSV, the figure's panels and lines,
the terms by family, and the command line. (tests/test_train.py plots real runs.)"""
import dataclasses
import json

import matplotlib
import numpy as np
import pytest

import plot
from config import Config
from helpers import evaluations, kept_figures, write_record, write_run_dir

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def fenet_cfg(**kw):
    return {**dataclasses.asdict(Config(task="cheetah_run", obs="state")), **kw}


def png_size(path):
    """(width, height) in pixels of a PNG: the figure's size in inches times its dpi."""
    header = path.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(header[16:20], "big"), int.from_bytes(header[20:24], "big")


def test_the_experts_return_is_read_from_its_shipped_file_and_a_missing_one_named(tmp_path):
    shipped = json.loads((plot.EXPERTS / "walker_walk.json").read_text())
    assert plot.expert_return("walker_walk", "optimal") == shipped["optimal"]["return_mean"]
    (tmp_path / "cheetah_run.json").write_text(json.dumps(
        {"optimal": {"return_mean": 7}, "suboptimal_note": "none yet", "other": {}}))
    assert plot.expert_return("cheetah_run", "optimal", tmp_path) == 7.0
    with pytest.raises(SystemExit) as e:
        plot.expert_return("cheetah_run", "suboptimal", tmp_path)
    assert str(e.value) == (f"error: {tmp_path / 'cheetah_run.json'} has no 'suboptimal' expert; "
                            "it has optimal, other")
    with pytest.raises(SystemExit) as e:
        plot.expert_return("walker_walk", "optimal", tmp_path)
    assert str(e.value) == (f"error: no {tmp_path / 'walker_walk.json'}; `python experts.py "
                            "export --task walker_walk` writes it")


def test_a_run_is_a_folder_with_config_and_metrics_or_a_record_of_them(tmp_path):
    assert plot.is_run(write_run_dir(tmp_path / "run", fenet_cfg(), evaluations([1])))
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "config.json").write_text("{}")
    assert not plot.is_run(tmp_path / "half") and not plot.is_run(tmp_path / "none")
    assert plot.is_run(write_record(tmp_path / "r.json", fenet_cfg(), []))
    for name, text in (("no_metrics.json", '{"config": {}}'), ("list.json", "[1]"),
                       ("broken.json", "{"), ("r.txt", '{"config": {}, "metrics": []}')):
        (tmp_path / name).write_text(text)
        assert not plot.is_run(tmp_path / name), name
    assert not plot.is_run(plot.EXPERTS / "cheetah_run.json")


def test_folders_expand_to_their_runs_in_name_order_each_run_once(tmp_path, capsys):
    cfg, rows = fenet_cfg(), evaluations([1, 2])
    held = write_run_dir(tmp_path / "sweeps" / "two" / "fenet_s0" / "run", cfg, rows)  # depth 3
    write_record(held / "inside.json", cfg, evaluations([9]))  # inside a run: never searched
    write_record(tmp_path / "sweeps" / "two" / "b.json", cfg, evaluations([5]))
    write_record(tmp_path / "sweeps" / "two" / "a.json", cfg, evaluations([4]))
    deep = tmp_path / "sweeps" / "1" / "2" / "3" / "deep.json"  # depth 4
    write_record(deep, cfg, evaluations([3]))
    again = write_record(tmp_path / "records" / "fenet_s0.json", cfg, rows)  # the held run's record
    later = write_record(tmp_path / "records" / "later.json", cfg, evaluations([6]))  # after it
    empty = tmp_path / "empty"
    empty.mkdir()
    assert plot.expand([tmp_path / "sweeps", tmp_path / "records", held, empty,
                        tmp_path / "nope"]) == [
        tmp_path / "sweeps" / "two" / "a.json", tmp_path / "sweeps" / "two" / "b.json", held,
        later, empty, tmp_path / "nope"]
    assert capsys.readouterr().err == (f"skipping {again}: the same run as {held}\n"
                                       f"skipping {held}: the same run as {held}\n")
    reordered = write_record(tmp_path / "other" / "r.json", dict(reversed(list(cfg.items()))), rows)
    assert plot.identity(reordered) == plot.identity(held)  # the same run, keys in any order
    assert plot.expand([tmp_path / "sweeps" / "1"]) == [deep]  # within three levels
    assert plot.identity(tmp_path / "nope") == str((tmp_path / "nope").resolve())
    assert plot.identity(again) == plot.identity(held) != plot.identity(empty)


def test_a_run_reads_its_test_returns_against_steps_or_episodes(tmp_path):
    rows = evaluations([10, 20], std=3.0, prior=[1, 2])
    folder = write_run_dir(tmp_path / "run", fenet_cfg(), rows)
    assert plot.read_run(folder) == (fenet_cfg(), rows)
    running = write_run_dir(tmp_path / "running", fenet_cfg(), rows, partial='{"env_steps": 30')
    assert plot.read_run(running) == (fenet_cfg(), rows)  # the line being written: not yet
    assert plot.read_run(write_record(tmp_path / "r.json", {"a": 1}, rows)) == ({"a": 1}, rows)
    cfg, x, mean, std = plot.load_run(folder)
    assert cfg == fenet_cfg() and x.tolist() == [1000, 2000]
    assert mean.tolist() == [10, 20] and std.tolist() == [3, 3]
    _, x, mean, std = plot.load_run(folder, "test/prior_", "episode")
    assert (x.tolist(), mean.tolist(), std.tolist()) == ([10, 20], [1, 2], [2, 2])


def test_a_label_names_the_agent_and_its_settings_off_their_defaults():
    assert plot.label_of(fenet_cfg(obs="pixels")) == "FENet imitation rl"
    assert plot.label_of({"agent": "planet", "task": "x"}) == "planet"
    assert plot.label_of(fenet_cfg(mode="rl_only", sparse=True, expert="suboptimal",
                                   standardize=False, tiny=True, action_std=1.0)) == (
        "FENet rl only (sparse, obs state, expert suboptimal, action std 1.0, no standardize, "
        "tiny)")
    assert plot.label_of({"agent": "bc_rnn", "obs": "pixels", "scales_in_g": False}) == "bc_rnn"
    assert plot.label_of({"agent": "planet", "prior_on_agent_data": True,
                          "episode_starts": False}) == (
        "planet (prior on agent data, no episode starts)")


def test_runs_share_a_line_only_where_their_settings_agree(tmp_path, capsys):
    a = write_record(tmp_path / "a.json", fenet_cfg(seed=0, device="cuda"), evaluations([1, 2]))
    b = write_record(tmp_path / "b.json", fenet_cfg(seed=1, threads=1), evaluations([3, 4]))
    c = write_record(tmp_path / "c.json", fenet_cfg(free_nats=2.0), evaluations([5], prior=[6]))
    d = write_record(tmp_path / "d.json", fenet_cfg(expert_dir="/data/walker_set"),
                     evaluations([7]))
    e = write_record(tmp_path / "e.json", fenet_cfg(seed=3), [{"episode": 0, "env_steps": 5}])
    p = write_record(tmp_path / "p.json", {"agent": "planet", "task": "walker_walk"},
                     evaluations([8]))
    groups = plot.group_runs([a, b, c, d, e, p, None, tmp_path / "nope"])
    assert capsys.readouterr().err == (f"skipping None: not a run directory or record\n"
                                       f"skipping {tmp_path / 'nope'}: not a run directory or "
                                       "record\n")
    label = "FENet imitation rl (obs state)"
    assert {t: sorted(g) for t, g in groups.items()} == {
        "cheetah_run": sorted([f"{label} [free nats 3.0]", f"{label} [free nats 2.0]",
                               f"{label} [free nats 2.0] [policy prior]",
                               f"{label} [free nats 3.0, expert dir walker_set]"]),
        "walker_walk": ["planet"]}
    same = groups["cheetah_run"][f"{label} [free nats 3.0]"]
    assert [(s.tolist(), m.tolist()) for s, m, _ in same] == [([1000, 2000], [1, 2]),
                                                              ([1000, 2000], [3, 4])]
    by_episode = plot.group_runs([p], x="episode")["walker_walk"]["planet"]
    assert by_episode[0][0].tolist() == [10]
    assert plot.settings_that_differ([{"seed": 0, "obs": "a", "lr": 1}, {"seed": 1, "obs": "b"}]) \
        == ["lr"]  # seed never splits, obs is in the label, lr is missing from one
    # a field a run predates is what it did then (config.BEFORE), not a setting of its own
    old, new = {"seed": 0, "candidates": 300}, {"seed": 1, "candidates": 300}
    assert plot.settings_that_differ([old, {**new, "plan_int8": False}]) == []
    assert plot.settings_that_differ([old, {**new, "plan_int8": True}]) == ["plan_int8"]


def test_the_mean_and_band_of_runs_of_unequal_length(capsys):
    one = (np.array([10, 20, 30]), np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.5, 0.5]))
    two = (np.array([10, 20]), np.array([3.0, 6.0]), np.array([9.0, 9.0]))
    steps, mean, band, count = plot.aggregate([one, two], "cheetah_run: fenet")
    assert steps.tolist() == [10, 20, 30] and mean.tolist() == [2, 4, 3]
    assert band.tolist() == [1, 2, 0.5]  # the std across runs; alone, the run's own std
    assert count.tolist() == [2, 2, 1]
    assert capsys.readouterr().err == ("note: cheetah_run: fenet: 2 runs, but only 1 reach some "
                                       "points (up to x=30); those points average fewer runs\n")
    late = (np.array([20, 30]), np.array([5.0, 7.0]), np.array([1.0, 1.0]))
    assert plot.aggregate([one, late], "late")[3].tolist() == [1, 2, 2]
    assert "only 1 reach some points (up to x=10)" in capsys.readouterr().err
    steps, mean, band, count = plot.aggregate([two], "alone")
    assert band.tolist() == [9, 9] and count.tolist() == [1, 1]
    assert capsys.readouterr().err == ""


def test_the_csv_holds_each_lines_points(tmp_path, capsys):
    runs = [write_record(tmp_path / f"{s}.json", fenet_cfg(seed=s), evaluations(r, prior=[0, 1]))
            for s, r in ((0, [10, 20]), (1, [30, 40]))]
    runs.append(write_record(tmp_path / "p.json", {"agent": "planet", "task": "walker_walk"},
                       evaluations([5], std=4.0)))
    out = plot.write_csv(runs, tmp_path / "c.csv", x="episode")
    assert out == tmp_path / "c.csv" and out.read_text().splitlines() == [
        "task,label,runs,episode,test_return_mean,test_return_std",
        "cheetah_run,FENet imitation rl (obs state),2,10,20.00,10.00",
        "cheetah_run,FENet imitation rl (obs state),2,20,30.00,10.00",
        "cheetah_run,FENet imitation rl (obs state) [policy prior],2,10,0.00,0.00",
        "cheetah_run,FENet imitation rl (obs state) [policy prior],2,20,1.00,0.00",
        "walker_walk,planet,1,10,5.00,4.00"]
    assert plot.write_csv(runs[2:], tmp_path / "s.csv").read_text().splitlines()[1] == \
        "walker_walk,planet,1,1000,5.00,4.00"
    runs.append(write_record(tmp_path / "q.json", {"agent": "planet", "task": "walker_walk"},
                       evaluations([5, 6])))
    capsys.readouterr()
    plot.write_csv(runs[2:], tmp_path / "u.csv")
    assert capsys.readouterr().err.startswith("note: walker_walk: planet: 2 runs, but only 1")


def test_the_figure_has_a_panel_per_task_a_line_per_label_and_the_experts_line(tmp_path, capsys,
                                                                               monkeypatch):
    runs = [write_record(tmp_path / "f.json", fenet_cfg(), evaluations([10, 20], prior=[1, 2])),
            write_record(tmp_path / "p.json", {"agent": "planet", "task": "walker_walk"},
                   evaluations([5]))]
    fig = plot.curves(runs, x="episode", expert="optimal")
    cheetah, walker = fig.axes
    assert (cheetah.get_title(), walker.get_title()) == ("cheetah_run", "walker_walk")
    assert cheetah.get_xlabel() == plot.X_AXES["episode"] and cheetah.get_ylabel() == "test return"
    expert = plot.expert_return("cheetah_run", "optimal")
    styles = {line.get_label(): (line.get_linestyle(), list(line.get_ydata()))
              for line in cheetah.get_lines()}
    assert styles == {f"optimal expert ({expert:.0f})": (":", [expert, expert]),
                      "FENet imitation rl (obs state) (n=1)": ("-", [10, 20]),
                      "FENet imitation rl (obs state) [policy prior] (n=1)": ("--", [1, 2])}
    assert [t.get_text() for t in cheetah.get_legend().get_texts()] == list(styles)
    posterior = cheetah.get_lines()[1]
    assert list(posterior.get_xdata()) == [10, 20]  # by episode, as asked
    assert (posterior.get_marker(), posterior.get_markersize()) == ("o", 2.5)
    band = cheetah.collections[0]  # mean +- the std of the one run's test episodes
    corners = {tuple(v) for v in band.get_paths()[0].vertices}
    assert {(10, 9), (20, 19), (10, 11), (20, 21)} <= corners
    assert tuple(band.get_facecolor()[0][:3]) == matplotlib.colors.to_rgb(posterior.get_color())
    assert len(cheetah.collections) == 2 and not cheetah.containers  # two bands, no error bar
    [bar] = walker.containers  # one point: an error bar as well as its band
    assert list(bar.lines[0].get_xdata()) == [10] and list(bar.lines[0].get_ydata()) == [5]
    [segment] = bar.lines[2][0].get_segments()
    assert segment.tolist() == [[10, 4], [10, 6]]  # +- its std of 1
    assert [cap.get_markersize() for cap in bar.lines[1]] == [6, 6]  # caps of 3 points a side
    assert band.get_facecolor()[0][3] == pytest.approx(0.2)  # a band the line shows through
    planet = [ln for ln in walker.get_lines() if ln.get_label() == "planet (n=1)"][0]
    assert matplotlib.colors.to_rgb(bar.lines[0].get_color()) == matplotlib.colors.to_rgb(
        planet.get_color()) != matplotlib.colors.to_rgb("gray")  # the expert's line is gray
    assert matplotlib.colors.to_rgb(walker.get_lines()[0].get_color()) == \
        matplotlib.colors.to_rgb("gray")
    plt.close(fig)
    figures = plt.get_fignums()
    assert plot.plot(runs, tmp_path / "f.png") == tmp_path / "f.png"
    assert png_size(tmp_path / "f.png") == (2 * 5 * 120, int(3.8 * 120))  # 5 x 3.8 in a panel
    assert plt.get_fignums() == figures  # plot() leaves no figure open
    drawn, real = [], plot.curves
    monkeypatch.setattr(plot, "curves", lambda *a: drawn.append(a[1:]) or real(*a))
    plot.plot(runs[:1], tmp_path / "g.png", "episode", "suboptimal")
    assert drawn == [("episode", "suboptimal")]
    assert png_size(tmp_path / "g.png") == (5 * 120, int(3.8 * 120))
    monkeypatch.undo()
    shorter = write_record(tmp_path / "s.json", fenet_cfg(seed=1), evaluations([30]))
    capsys.readouterr()
    plt.close(plot.curves(runs[:1] + [shorter]))
    assert capsys.readouterr().err == ("note: cheetah_run: FENet imitation rl (obs state): 2 "
                                       "runs, but only 1 reach some points (up to x=2000); those "
                                       "points average fewer runs\n")
    fig = plot.curves(runs[:1])
    assert [line.get_linestyle() for line in fig.axes[0].get_lines()] == ["-", "--"]  # no expert
    assert fig.axes[0].get_xlabel() == "environment steps"
    plt.close(fig)
    with pytest.raises(SystemExit) as e:
        plot.curves([write_record(tmp_path / "none.json", fenet_cfg(), evaluations([]))])
    assert str(e.value) == "error: no evaluations found in the given run directories"


def test_terms_are_drawn_by_family_expert_solid_agent_dashed(tmp_path, monkeypatch):
    rows = [{"episode": 1, "env_steps": 100, "expert/F/obs": 1.0, "agent/F/obs": 2.0,
             "L": 0.5, "note": "text", "flag": True},
            {"episode": 2, "env_steps": 200, "expert/F/obs": 1.5, "L": 0.25}]
    assert {k: (x.tolist(), y.tolist()) for k, (x, y) in plot.load_terms(
        write_record(tmp_path / "a.json", {}, rows)).items()} == {
        "episode": ([100, 200], [1, 2]), "expert/F/obs": ([100, 200], [1, 1.5]),
        "agent/F/obs": ([100], [2]), "L": ([100, 200], [0.5, 0.25]), "flag": ([100], [True])}
    kept = kept_figures(monkeypatch)
    folder = write_run_dir(tmp_path / "run_b.2", {}, [{"env_steps": 100, "G_RL/reward": -1.0}])
    out, titles = plot.plot_terms([tmp_path / "a.json", folder, tmp_path / "nope"],
                                  tmp_path / "t.png")
    assert out == tmp_path / "t.png" and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert titles == ["F_t (Eq. proposed_fe)", "G^RL (Eq. rlG)", "value (Eq. value_loss)"]
    [fig] = kept
    drawn = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in drawn] == titles and len(fig.axes) == 3
    assert [(ln.get_label(), ln.get_linestyle(), ln.get_marker()) for ln in drawn[0].get_lines()] \
        == [("a: expert/F/obs", "-", "."), ("a: agent/F/obs", "--", ".")]  # named by run
    assert drawn[0].get_ylabel() == "nats" and drawn[0].get_xlabel() == "environment steps"
    assert list(drawn[0].get_lines()[0].get_xdata()) == [100, 200]
    assert [ln.get_label() for ln in drawn[1].get_lines()] == ["run_b.2: G_RL/reward"]
    _, titles = plot.plot_terms([folder], tmp_path / "one.png")
    assert titles == ["G^RL (Eq. rlG)"]
    assert [ln.get_label() for ln in kept[1].axes[0].get_lines()] == ["G_RL/reward"]  # one run
    assert [ax.get_visible() for ax in kept[1].axes] == [True, False, False]
    assert png_size(tmp_path / "one.png") == (1500, 360)  # 15 x 3.6 in a row of three panels
    longer = write_record(tmp_path / "long.json", {}, [
        {"env_steps": 100 * i, "F/obs": 1.0, "L": 1.0, "G_IL/entropy": 1.0, "updates_per_s": 9}
        for i in range(3)])
    _, titles = plot.plot_terms([longer], tmp_path / "long.png")
    assert len(titles) == 4 and len(kept[2].axes) == 6  # two rows of three
    assert [ax.get_visible() for ax in kept[2].axes] == [True] * 4 + [False] * 2
    assert kept[2].axes[0].get_lines()[0].get_marker() == "None"  # three points: a line alone
    assert png_size(tmp_path / "long.png") == (1500, 720)
    assert [len(ln.get_xdata()) for ln in kept[2].axes[1].get_lines()] == [3]  # alone: drawn
    beside = write_record(tmp_path / "beside.json", {}, [  # G^IL's constant entropy, a KL
        {"env_steps": 100 * i, "expert/G_IL/policy_kl": 1.0 / (i + 1),
         "expert/G_IL/entropy": 34.05} for i in range(3)])
    plot.plot_terms([beside], tmp_path / "beside.png")
    lines = kept[3].axes[0].get_lines()
    assert [(ln.get_label(), len(ln.get_xdata())) for ln in lines] == [
        ("expert/G_IL/policy_kl", 3), ("expert/G_IL/entropy = 34.05 throughout", 0)]
    assert [t.get_text() for t in kept[3].axes[0].get_legend().get_texts()] == [
        ln.get_label() for ln in lines]  # named in the legend, with its value
    bc = write_record(tmp_path / "bc.json", {}, [  # what baselines.BCAgent and FENet log
        {"env_steps": 100, "expert/BC/policy_prior": 2.0, "expert/BC/obs": 9.0, "loss": 29.0,
         "grad_norm/policy": 3.0}])
    fenet = write_record(tmp_path / "fenet.json", {}, [
        {"env_steps": 100, "expert/F/obs": 9.0, "expert/F": 50.0, "expert/F_IL": 51.0,
         "agent/F_RL": 60.0}])
    _, titles = plot.plot_terms([bc], tmp_path / "bc.png")
    assert titles == ["objectives: F_t, F_IL (Eq. fil), F_RL (Eq. frl), loss",
                      "behavioural cloning (baselines.BCAgent)", "gradient norms"]
    assert [[ln.get_label() for ln in ax.get_lines()] for ax in kept[4].axes[:3]] == [
        ["loss"], ["expert/BC/policy_prior", "expert/BC/obs"], ["grad_norm/policy"]]
    _, titles = plot.plot_terms([fenet], tmp_path / "fenet.png")
    assert [[ln.get_label() for ln in ax.get_lines()] for ax in kept[5].axes[:2]] == [
        ["expert/F/obs"], ["expert/F", "expert/F_IL", "agent/F_RL"]]  # the sums apart
    with pytest.raises(SystemExit) as e:
        plot.plot_terms([tmp_path / "nope"], tmp_path / "none.png")
    assert str(e.value) == "error: no run directory or record among the given paths"


def test_the_command_line_draws_curves_a_csv_or_the_terms(tmp_path, capsys, monkeypatch):
    runs = tmp_path / "records"
    write_record(runs / "f.json", fenet_cfg(), evaluations([10, 20]))
    write_record(runs / "g.json", fenet_cfg(seed=1), evaluations([30]))
    drawn = []
    real = plot.plot
    monkeypatch.setattr(plot, "plot", lambda *a: drawn.append(a[2:]) or real(*a))
    plot.main([str(runs), "--out", str(tmp_path / "c.png"), "--csv", str(tmp_path / "c.csv"),
               "--x", "episode", "--expert", "suboptimal"])
    assert capsys.readouterr().out == f"{tmp_path / 'c.png'}\n{tmp_path / 'c.csv'}\n"
    assert drawn == [("episode", "suboptimal")]
    assert (tmp_path / "c.csv").read_text().splitlines()[1:] == [
        "cheetah_run,FENet imitation rl (obs state),2,10,20.00,10.00",
        "cheetah_run,FENet imitation rl (obs state),1,20,20.00,1.00"]
    plot.main([str(runs / "f.json"), "--out", str(tmp_path / "d.png")])
    assert drawn[-1] == ("env_steps", None) and not (tmp_path / "curves.csv").exists()
    assert capsys.readouterr().out == f"{tmp_path / 'd.png'}\n"
    plot.main([str(runs), "--terms", "--out", str(tmp_path / "t.png")])
    assert capsys.readouterr().out == f"{tmp_path / 't.png'}\n" and len(drawn) == 2
    monkeypatch.chdir(tmp_path)
    plot.main([str(runs / "g.json")])
    assert capsys.readouterr().out == "curves.png\n" and (tmp_path / "curves.png").exists()
    import envs
    monkeypatch.setattr(envs, "use_headless_gl", lambda: drawn.append("headless"))
    monkeypatch.setattr(plot, "plot_beliefs", lambda d, out: [f"{d.name} in {out}", "b.png"])
    plot.main(["--beliefs", str(runs / "f.json"), str(runs / "g.json"), "--out", "x.png"])
    assert capsys.readouterr().out == "f.json in x.png\nb.png\n" and drawn[-1] == "headless"
    plot.main([str(runs / "g.json"), "--out", "figures/new/c.png"])  # its folder is made
    assert (tmp_path / "figures" / "new" / "c.png").exists()
    (tmp_path / "file").write_text("")  # a file where a folder must go
    for flags, message in ((["--x", "time"], "invalid choice: 'time'"),
                           (["--expert", "best"], "invalid choice: 'best'"),
                           (["--out", "file/c.png"], "--out file/c.png: cannot write there ("),
                           (["--csv", "file/c.csv"], "--csv file/c.csv: cannot write there (")):
        before = len(drawn)
        with pytest.raises(SystemExit):
            plot.main([str(runs), *flags])
        assert message in capsys.readouterr().err and len(drawn) == before  # nothing drawn
    with pytest.raises(SystemExit) as e:  # a typo, or `runs/*` where there are no runs
        plot.main([str(runs), "runs/*", "--terms"])
    assert e.value.code == 2 and capsys.readouterr().err.endswith(
        "error: runs/*: no such file or folder; give run directories made by train.py or "
        "baselines.py, records of them (.json) or folders of those\n")
