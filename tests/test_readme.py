"""Every `python SCRIPT.py ...` command README.md shows parses with that script's own flags, so
a flag renamed or dropped in a script fails here, not in a reader's shell. Only the parse: each
script's main() is run up to its first parse_args, which then stops it (nothing is trained).
And every flag of every entry point has help text, so that `--help` says what each does."""
import argparse
import importlib
import itertools
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
COMMAND = re.compile(r"python ([a-z_]+)\.py\b(.*)")
OPTIONAL = re.compile(r"\[([^\]]*)\]")  # `[--sparse]`: the command with it and without it
CHOICE = re.compile(r"\{([^}]*)\}")  # `{imitation_rl,rl_only}`: one command for each


def readme_commands():
    """(script, argv) for every command of README.md: the lines of its bash blocks (a `cmd &&`
    before python dropped, comments dropped) and the commands in backticks in its prose (a bare
    `python SCRIPT.py` names the tool, not a command). Optional parts and choices expanded."""
    text = (ROOT / "README.md").read_text()
    lines = [line for block in re.findall(r"```bash\n(.*?)```", text, re.S)
             for line in block.splitlines()]
    lines += [" ".join(span.split()) for span in re.findall(r"`(python [a-z_]+\.py[^`]*)`", text)]
    commands = []
    for line in lines:
        match = COMMAND.search(line)
        if not match or not match.group(2).strip():
            continue
        for variant in expand(match.group(2)):
            commands.append((match.group(1), shlex.split(variant, comments=True)))
    return commands


def expand(args):
    """Every reading of `args` with [optional] parts in or out and one of each {a,b} choice."""
    parts = OPTIONAL.split(args)  # text, optional, text, optional, ...
    texts, optionals = parts[0::2], parts[1::2]
    for picks in itertools.product((False, True), repeat=len(optionals)):
        line = texts[0] + "".join((o if pick else "") + t
                                  for o, pick, t in zip(optionals, picks, texts[1:]))
        choices = CHOICE.findall(line)
        for chosen in itertools.product(*(c.split(",") for c in choices)):
            out = line
            for c, pick in zip(choices, chosen):
                out = out.replace("{" + c + "}", pick, 1)
            yield out


class Parsed(BaseException):
    """Raised by the first parse_args that succeeds; a BaseException, so no script's own
    `except Exception` or `except ValueError` takes it."""


def test_expand_reads_optional_parts_and_choices():
    assert list(expand(" --task t [--sparse]")) == [" --task t ", " --task t --sparse"]
    assert list(expand(" --mode {a,b} [--x {c,d}]")) == [
        " --mode a ", " --mode b ", " --mode a --x c", " --mode a --x d", " --mode b --x c",
        " --mode b --x d"]


def test_readme_shows_commands_of_every_entry_point():
    commands = readme_commands()
    scripts = {script for script, _ in commands}
    assert {"train", "baselines", "experts", "sweep", "plot"} <= scripts, scripts
    assert len(commands) > 30


@pytest.mark.parametrize("script,argv", readme_commands(),
                         ids=lambda x: x if isinstance(x, str) else " ".join(x))
def test_each_readme_command_parses(script, argv, monkeypatch):
    parse = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, args=None, namespace=None):
        raise Parsed(parse(self, args, namespace))
    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
    module = importlib.import_module(script)
    try:
        module.main(argv)
    except Parsed:
        return
    except SystemExit as e:
        assert e.code == 0 and "--help" in argv, f"python {script}.py {' '.join(argv)}: {e}"
        return
    pytest.fail(f"python {script}.py {' '.join(argv)} returned before parsing its flags")


ENTRY_POINTS = ["train", "baselines", "experts", "sweep", "plot", "handover", "planning_gap",
                "bench"]


def options(parser, name):
    """('SCRIPT [COMMAND] --flag', its help) for each option of parser and its subcommands."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for command, sub in action.choices.items():
                yield from options(sub, f"{name} {command}")
        elif action.option_strings:
            yield f"{name} {action.option_strings[-1]}", action.help


@pytest.mark.parametrize("script", ENTRY_POINTS)
def test_every_flag_of_an_entry_point_says_what_it_does(script, monkeypatch):
    def stop(self, args=None, namespace=None):
        raise Parsed(self)  # the parser main() built, before it parses anything
    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", stop)
    with pytest.raises(Parsed) as e:
        importlib.import_module(script).main([])
    flags = dict(options(e.value.args[0], script))
    assert len(flags) > 3 and [flag for flag, text in flags.items() if text is None] == []
