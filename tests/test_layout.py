"""The project's layout as the brief fixes it: imports run one way (no module imports one that
imports it), and importing a module changes nothing outside it, so that an entry point's
envs.use_headless_gl() still comes before dm_control reads MUJOCO_GL."""
import ast
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def project_imports(folder):
    """{module: the project's modules it imports}, for the flat modules of `folder`; imports
    inside functions count, as they too make a cycle when they run."""
    modules = {path.stem: path for path in Path(folder).glob("*.py")}
    graph = {}
    for name, path in modules.items():
        names = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
        graph[name] = sorted(names & modules.keys() - {name})
    return graph


def cycle_through(graph, start):
    """A path of `graph` from `start` back to itself, or None."""
    paths, seen = [[start]], set()
    while paths:
        path = paths.pop()
        for nxt in graph[path[-1]]:
            if nxt == start:
                return path + [start]
            if nxt not in seen:
                seen.add(nxt)
                paths.append(path + [nxt])
    return None


def import_cycles(graph):
    """Every module that reaches itself through `graph`, with the path it takes."""
    return [cycle for cycle in (cycle_through(graph, m) for m in sorted(graph)) if cycle]


def test_the_cycle_finder_finds_a_cycle_through_a_function_level_import(tmp_path):
    (tmp_path / "a.py").write_text("import b\n")
    (tmp_path / "b.py").write_text("import os\nfrom c import x\n")
    (tmp_path / "c.py").write_text("def f():\n    import a.sub\n")
    (tmp_path / "d.py").write_text("import a\nfrom . import d\n")  # no cycle through d
    graph = project_imports(tmp_path)
    assert graph == {"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}
    assert import_cycles(graph) == [["a", "b", "c", "a"], ["b", "c", "a", "b"],
                                    ["c", "a", "b", "c"]]


def test_the_projects_imports_run_one_way():
    graph = project_imports(ROOT)
    assert {"fenet", "rssm", "losses", "train", "baselines", "envs"} <= graph.keys()
    assert "rssm" in graph["fenet"] and "losses" in graph["fenet"]  # the graph is read
    assert import_cycles(graph) == []


def test_importing_every_module_sets_no_environment_variable_and_loads_no_simulator():
    """In a fresh process without MUJOCO_GL: import every flat module in turn; none may change
    os.environ or load dm_control or mujoco, which read MUJOCO_GL once, at their import."""
    script = """
import importlib, json, os, sys
changed = {}
for name in sys.argv[1:]:
    before = dict(os.environ)
    importlib.import_module(name)
    diff = sorted(k for k in set(before) | set(os.environ) if before.get(k) != os.environ.get(k))
    if diff:
        changed[name] = diff
gl = [m for m in sys.modules if m.split(".")[0] in ("dm_control", "mujoco")]
print(json.dumps({"changed": changed, "gl": gl, "n": len(sys.argv) - 1}))
"""
    names = sorted(path.stem for path in ROOT.glob("*.py"))
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    out = subprocess.run([sys.executable, "-c", script, *names], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.splitlines()[-1]) == {"changed": {}, "gl": [], "n": len(names)}
