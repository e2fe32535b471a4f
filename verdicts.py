"""A sweep's results: each claim of Sec. 4.1-4.4 checked on the runs' final test returns, and
results/NAME.{csv,png,md} once every run of experiment NAME is done. Runs are experiments.Run
objects."""
import time

import numpy as np

import plot


def final_returns(runs):
    """{task: {agent: [last test return of each seed]}} of the finished runs: the last within
    the episodes asked for (a sweep of --episodes 10 reads a 30-episode run at its 10th)."""
    out = {}
    for r in runs:
        tests = [x["test/return_mean"] for x in r.metrics()
                 if "test/return_mean" in x and x.get("episode", 0) <= r.episodes]
        if tests:
            out.setdefault(r.task, {}).setdefault(r.agent, []).append(tests[-1])
    return out


def verdicts(name, final):
    """One line per claim of Sec. 4.1-4.4: supported or not, with the numbers. A comparison
    whose gap is smaller than the seeds' spread (the larger standard deviation over seeds of
    the two sides) says so: at 3 seeds such an order is not a finding either way. A claim
    about an agent with no final return (no finished run) is not supported."""
    mean = {t: {a: float(np.mean(v)) for a, v in agents.items()} for t, agents in final.items()}

    def best(task, *agents):
        return max(agents, key=mean[task].__getitem__, default=None)  # agents with runs

    def runner_up(task, first):
        return best(task, *(a for a in mean[task] if a != first))
    checks = []  # (task, text, holds, the pairs of sides it rests on: agents or numbers)
    for task, m in sorted(mean.items()):
        if name == "dense":
            checks.append((task, "PlaNet with demonstrations above PlaNet",
                           m.get("planet_demos", -np.inf) > m.get("planet", np.inf),
                           [("planet_demos", "planet")]))
            if task == "quadruped_walk":
                checks.append((task, "FENet best", best(task, *m) == "fenet",
                               [("fenet", runner_up(task, "fenet"))]))
            if task == "cheetah_run":
                top = 0.9 * max(m.values())
                checks.append((task, "FENet within 10% of the best",
                               m.get("fenet", -np.inf) >= top, [("fenet", top)]))
        elif name == "sparse":
            checks.append((task, "FENet above PlaNet and PlaNet with demonstrations",
                           best(task, *m) == "fenet", [("fenet", runner_up(task, "fenet"))]))
            if task == "cheetah_run":  # "not able to get even a single reward": both
                for agent, label in (("planet", "PlaNet"),
                                     ("planet_demos", "PlaNet with demonstrations")):
                    checks.append((task, f"{label} gets no reward (< 1)",
                                   m.get(agent, np.inf) < 1, []))
        elif name == "suboptimal":
            expert = plot.expert_return(task, "suboptimal")
            checks.append((task, f"FENet above the suboptimal expert's {expert:.0f}",
                           m.get("fenet", -np.inf) > expert, [("fenet", expert)]))
            for bc in ("bc_rnn", "bc_rnn_decoder"):
                checks.append((task, f"{bc} not above the expert", m.get(bc, np.inf) <= expert,
                               [(bc, expert)]))
        elif name == "planner":
            for preset in sorted(a for a in m if a.startswith("planet_") and a != "planet_paper"):
                checks.append((task, f"PlaNet with the {preset[len('planet_'):]} planner "
                               "within 20% of the paper's planner",
                               "planet_paper" in m and abs(m[preset] - m["planet_paper"])
                               <= 0.2 * abs(m["planet_paper"]), []))
        elif name == "ablation":
            order = sorted(m, key=m.get, reverse=True)
            if task == "walker_walk":
                checks.append((task, "imitation RL best", order[0] == "fenet",
                               [("fenet", runner_up(task, "fenet"))]))
            if task == "cheetah_run":
                checks.append((task, "imitation only best, imitation RL second",
                               order[:2] == ["fenet_imitation_only", "fenet"],
                               list(zip(order, order[1:3]))))

    def ties(task, pairs):  # " (...)" naming each pair whose gap lies within the seeds' spread
        def side(x):
            v = final[task].get(x, [np.nan]) if isinstance(x, str) else [x]
            return float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else 0.0, x
        notes = []
        for (ma, sa, a), (mb, sb, b) in ((side(a), side(b)) for a, b in pairs
                                         if b is not None):  # None: no runner-up
            if abs(ma - mb) < max(sa, sb):
                name_b = b if isinstance(b, str) else f"{b:.0f}"
                notes.append(f"{a} - {name_b} = {ma - mb:.0f}, within the seeds' spread, "
                             f"std {max(sa, sb):.0f}")
        return f" ({'; '.join(notes)})" if notes else ""
    numbers = "; ".join(f"{t}: " + ", ".join(
        f"{a} {v:.0f} ({', '.join(f'{x:.0f}' for x in final[t][a])})" for a, v in sorted(m.items()))
        for t, m in sorted(mean.items()))
    return [f"- {'supported' if ok else 'not supported'}: {task}: {text}{ties(task, pairs)}"
            for task, text, ok, pairs in checks], numbers


def summarise(name, spec, runs, results, suffix="", budget=""):
    """results/NAME{suffix}.{csv,png} and NAME{suffix}.md once every run is done (suffix:
    "_pixels", "_tiny", "_seeds1", "_episodes10" for sweeps beside the spec's states' one;
    budget: the sweep's --seeds and --episodes where given, e.g. " --seeds 5", so that the .md
    names the command that made it)."""
    results.mkdir(parents=True, exist_ok=True)
    sources = [r.results() for r in runs]  # run directories, else records
    out = results / f"{name}{suffix}"
    plot.plot(sources, out.with_suffix(".png"), x="episode", expert=spec.get("expert_line"))
    plot.write_csv(sources, out.with_suffix(".csv"), x="episode")
    lines, numbers = verdicts(name, final_returns(runs))
    flags = (" --obs pixels" if "_pixels" in suffix else "") + (
        " --tiny" if "_tiny" in suffix else "") + budget
    text = [f"# {name}: Sec. {spec['section']}", "", f"Claim: {spec['claim']}.", "",
            f"Runs: {len(runs)} ({', '.join(spec['agents'])} on {', '.join(spec['tasks'])}); "
            f"final test return, mean over seeds (each seed): {numbers}.", "", *lines, "",
            f"Written by `python sweep.py {name}{flags}` on {time.strftime('%Y-%m-%d')}."]
    out.with_suffix(".md").write_text("\n".join(text) + "\n")
    return out.with_suffix(".md")
