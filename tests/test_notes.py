"""NOTES.md maps the paper to the code as `file.py:N text`; each reference must still hold. The
mutation audit's settings (pyproject.toml, NOTES section 6) must name every module."""
import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REF = re.compile(r"`([\w/]+\.py):(\d+) ([^`]+)`")


def test_every_notes_reference_points_at_its_line():
    notes = (ROOT / "NOTES.md").read_text()
    refs = REF.findall(notes)
    assert len(refs) > 30
    wrong = []
    for path, line, text in refs:
        lines = (ROOT / path).read_text().splitlines()
        n = int(line)
        if n > len(lines) or text not in lines[n - 1]:
            found = [i + 1 for i, x in enumerate(lines) if text in x]
            wrong.append(f"{path}:{line} {text!r} (found at {found})")
    assert not wrong, "stale NOTES.md references:\n" + "\n".join(wrong)


def test_every_paper_label_is_mapped():
    notes = (ROOT / "NOTES.md").read_text()
    for label in ("proposed_fe", "imitationG", "rlG", "fil", "frl", "value_loss", "expectedIL",
                  "expectedRL", "expectedFE", "expectedFE2", "expectedIL2", "fe", "posterior",
                  "obs_expectation"):
        assert f"`{label}`" in notes, label


def test_the_mutation_audit_copies_every_module_of_the_project():
    # mutmut builds its copy under mutants/ from pyproject.toml's two lists; a module left out
    # of both fails mutmut's first run at import, far from the cause (README, "mutmut run")
    settings = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mutmut"]
    listed = set(settings["source_paths"]) | set(settings["also_copy"])
    modules = {p.name for p in ROOT.glob("*.py")}
    assert modules <= listed, f"add to pyproject.toml's also_copy: {sorted(modules - listed)}"
    assert all((ROOT / name).exists() for name in listed), sorted(
        n for n in listed if not (ROOT / n).exists())
    assert {p.name for p in (ROOT / "tests").glob("test_*.py")} >= {
        Path(t).name for t in settings["pytest_add_cli_args_test_selection"]}
