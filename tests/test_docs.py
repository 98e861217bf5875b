"""The docs stay true: every command in the fenced shell blocks of README.md and docs/*.md composes its
config (``--cfg job``: Hydra composes, prints and exits, nothing trains) or, for a ``python -m`` tool,
exists and knows every option it is given (``--help``); every relative link points to a file."""
from __future__ import annotations

import concurrent.futures
import functools
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SHELL_BLOCKS = {"bash", "sh", "shell", "console"}
HYDRA_SCRIPTS = {"train.py", "eval.py", "predict.py"}
HYDRA_COMMANDS = {"train", "eval", "predict"}
TOOL_COMMANDS = {"export": "singleshot6d.predict.export", "check": "singleshot6d.data.check",
                 "board": "singleshot6d.capture.board", "label": "singleshot6d.capture.label"}
#: commands of other programs, not checked here: the install steps, the tests, W&B and TensorBoard
OTHER_PROGRAMS = {"pip", ".", "source", "rm", "wandb", "tensorboard", "git", "cd"}
OTHER_MODULES = {"venv", "pytest", "pip"}
PLACEHOLDERS = {"…", "..."}


def shell_lines(path: Path) -> list[tuple[int, str]]:
    """``(line number, command line)`` of every command in ``path``'s fenced shell blocks
    (continuation lines joined, comments and blank lines left out)."""
    out, lang, pending, start = [], None, "", 0
    for number, line in enumerate(path.read_text().split("\n"), 1):
        fence = re.match(r"^\s*```(\w*)", line)
        if fence:
            lang = fence.group(1) if lang is None else None
            continue
        if lang not in SHELL_BLOCKS:
            continue
        text = line.strip()
        if not pending:
            start = number
        if text.endswith("\\"):
            pending += text[:-1] + " "
            continue
        text, pending = pending + text, ""
        if text and not text.startswith("#"):
            out.append((start, text))
    return out


def split_commands(line: str) -> list[list[str]]:
    """A command line → its commands (split at ``&&``, ``;``, ``|``), as argument lists."""
    commands, current = [], []
    for token in shlex.split(line, comments=True):
        if token in ("&&", ";", "|", "||"):
            commands.append(current)
            current = []
        else:
            current.append(token)
    return [c for c in [*commands, current] if c]


def _fill_placeholders(args: list[str], multirun: bool) -> list[str]:
    """Drop ``…`` and ``[overrides]``, turn ``<run>`` into a plain name, and for a multirun keep the first
    value of each swept key (``object=ape,cat`` → ``object=ape``): ``--cfg job`` composes one job."""
    out = []
    for arg in args:
        if arg in PLACEHOLDERS or re.fullmatch(r"\[.*\]", arg) or arg in ("-m", "--multirun"):
            continue
        arg = re.sub(r"<([^>]*)>", lambda m: re.sub(r"[^A-Za-z0-9_.-]+", "_", m.group(1)), arg)
        key, eq, value = arg.partition("=")
        if multirun and eq and not key.startswith("-") and "," in value and not value.startswith(("[", "{")):
            arg = f"{key}={value.split(',')[0]}"
        out.append(arg)
    return out


def check_plan(args: list[str]) -> tuple[str, list[str] | None, list[str]]:
    """How to check one documented command: ``(kind, argv, options)``. kind ``compose``: a Hydra app,
    argv ``[train|eval|predict, overrides…, --cfg, job]``; ``help``: a tool, argv its ``--help`` command
    line and options those to find in its help; ``other``: another program, not checked; ``unknown``."""
    multirun = "-m" in args or "--multirun" in args
    program = args[0]
    if program in ("python", "python3") and len(args) > 1:
        if args[1] in HYDRA_SCRIPTS:
            return "compose", [args[1].removesuffix(".py"), *_fill_placeholders(args[2:], multirun), "--cfg", "job"], []
        if args[1] == "-m" and len(args) > 2:
            if args[2] in OTHER_MODULES:
                return "other", None, []
            if args[2].startswith("singleshot6d"):
                leading, rest = _leading_options(args[3:])
                return "help", [sys.executable, "-m", args[2], *leading, *_subcommand(rest), "--help"], _options(rest)
        if args[1].endswith(".py"):
            return "help", [sys.executable, args[1], "--help"], _options(args[2:])
    if program == "singleshot6d" and len(args) > 1:
        if args[1] in HYDRA_COMMANDS:
            return "compose", [args[1], *_fill_placeholders(args[2:], multirun), "--cfg", "job"], []
        if args[1] in TOOL_COMMANDS:
            return "help", [sys.executable, "-m", TOOL_COMMANDS[args[1]], "--help"], _options(args[2:])
    if program in OTHER_PROGRAMS:
        return "other", None, []
    return "unknown", None, []


def _leading_options(args: list[str]) -> tuple[list[str], list[str]]:
    """``args`` split before a subcommand that follows the tool's own options (``--dir mine`` of ``…
    trunk --dir mine next --minutes 90``, each ``--option value`` or ``--option=value``): those go into
    the ``--help`` command line, where a wrong one fails the parse; no split without such a subcommand."""
    i = 0
    while i < len(args) and args[i].startswith("--"):
        i += 1 if "=" in args[i] else 2
    return (args[:i], args[i:]) if 0 < i < len(args) and _subcommand(args[i:]) else ([], args)


def _subcommand(args: list[str]) -> list[str]:
    """The subcommand that ``args`` open with (``next`` of ``… trunk next --minutes 90``), whose own
    ``--help`` lists its options; nothing when the first argument is an option, a path or an override
    (a tool without subcommands prints its help for ``WORD --help`` too)."""
    return args[:1] if args and re.fullmatch(r"[a-z][a-z_]*", args[0]) else []


def _options(args: list[str]) -> list[str]:
    return [a.split("=")[0] for a in args if a.startswith("--")]


def compose_in_this_process(commands: list[list[str]]) -> list[tuple[int, str, str]]:
    """Each ``[train|eval|predict, arguments…]`` through its entry point (:mod:`singleshot6d.cli`, what
    ``python train.py`` runs) in this process, one after the other: ``(exit status, stdout, stderr)``."""
    import contextlib
    import io

    from hydra.core.global_hydra import GlobalHydra

    from singleshot6d import cli

    mains = {"train": cli.train_main, "eval": cli.eval_main, "predict": cli.predict_main}
    results = []
    for name, *args in commands:
        GlobalHydra.instance().clear()
        sys.argv = [f"{name}.py", *args]
        out, err, code = io.StringIO(), io.StringIO(), 0
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                mains[name]()
            except SystemExit as exit_:
                code = exit_.code if isinstance(exit_.code, int) else 1
            except Exception as error:  # noqa: BLE001 - reported as the command's failure
                code = 1
                print(f"{type(error).__name__}: {error}", file=err)
        results.append((code, out.getvalue(), err.getvalue()))
    return results


def compose(commands: list[list[str]]) -> list[tuple[int, str, str]]:
    """:func:`compose_in_this_process` in one fresh Python process at the repository root (as the docs'
    commands run there: ``-cd sweeps`` is relative to it)."""
    result = subprocess.run([sys.executable, __file__], input=json.dumps(commands), cwd=ROOT,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    return [tuple(r) for r in json.loads(result.stdout)]


@functools.lru_cache(maxsize=None)
def _run(argv: tuple[str, ...]) -> tuple[int, str, str]:
    """Run ``argv`` at the repository root once (a tool's ``--help`` serves all its documented uses)."""
    result = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300)
    return result.returncode, result.stdout, result.stderr


def check_all(commands: list[list[str]]) -> list[str | None]:
    """None for each documented command that checks out, else what is wrong."""
    plans = [check_plan(args) for args in commands]
    composed = iter(compose([argv for kind, argv, _ in plans if kind == "compose"]))
    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        helps = {argv: pool.submit(_run, tuple(argv)) for kind, argv, _ in plans if kind == "help"
                 for argv in [tuple(argv)]}
        problems = []
        for kind, argv, options in plans:
            if kind == "other":
                problems.append(None)
                continue
            if kind == "unknown":
                problems.append("not a command this test knows how to check (add it to tests/test_docs.py)")
                continue
            returncode, stdout, stderr = next(composed) if kind == "compose" else helps[tuple(argv)].result()
            if returncode != 0 or not stdout.strip():
                problems.append(f"exit {returncode}: {(stderr or stdout).strip()[-600:] or 'no output'}")
                continue
            unknown = [o for o in options if not re.search(rf"(?<![\w-]){re.escape(o)}(?![\w-])", stdout)]
            problems.append(f"option(s) not in its --help: {', '.join(unknown)}" if unknown else None)
    return problems


def documented_commands() -> list[tuple[str, list[str]]]:
    return [(f"{path.relative_to(ROOT)}:{number}", args)
            for path in DOCS for number, line in shell_lines(path) for args in split_commands(line)]


def test_the_docs_have_commands_of_every_kind():
    kinds = {check_plan(args)[0] for _, args in documented_commands()}
    assert {"compose", "help", "other"} <= kinds


def test_a_wrong_key_option_or_config_fails_the_check():
    problems = check_all([
        ["python", "train.py", "trainer.max_epoch=2"],
        ["python", "eval.py", "-m", "-cd", "sweeps", "-cn", "no_such_sweep"],
        ["singleshot6d", "predict", "model=tinny"],
        ["python", "-m", "singleshot6d.data.check", "ROOT", "--no-such-option"],
        ["python", "-m", "singleshot6d.no_such_module"],
        ["make", "all"],
        ["python", "-m", "singleshot6d.benchmarks.trunk", "next", "--replace"],  # an option of `ship`
        ["python", "-m", "singleshot6d.benchmarks.trunk", "--no-such-dir", "x", "next", "--minutes", "90"],
        ["python", "-m", "singleshot6d.benchmarks.trunk", "--dir", "mine", "ship", "--cooldown"],  # an option of `next`
        ["python", "train.py", "object=ape,cat", "-m", "data.root=<run dir>", "…"],
        ["python", "eval.py", "ckpt_path=logs/train/runs/<run>/checkpoints/last.ckpt"],
        ["python", "-m", "singleshot6d.benchmarks.trunk", "next", "--minutes", "90", "--cooldown"],
        ["python", "-m", "singleshot6d.benchmarks.trunk", "--dir", "mine", "next", "--minutes", "90", "--cooldown"],
    ])
    assert all(problems[:9]), problems
    assert "did you mean trainer.max_epochs" in problems[0]
    assert "--replace" in problems[6] and problems[7].startswith("exit 2") and "--cooldown" in problems[8]
    assert problems[9:] == [None, None, None, None]


@pytest.mark.slow
def test_every_documented_command_composes_its_config():
    commands = documented_commands()
    problems = [f"{where}: {shlex.join(args)}\n    {problem}"
                for (where, args), problem in zip(commands, check_all([args for _, args in commands])) if problem]
    assert not problems, "documented commands that do not work:\n" + "\n".join(problems)


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def test_every_relative_link_points_to_a_file():
    broken = []
    for path in DOCS:
        for number, line in enumerate(path.read_text().split("\n"), 1):
            for target in LINK.findall(line):
                if re.match(r"^[a-z]+:", target) or target.startswith("#"):
                    continue
                if not (path.parent / target.split("#")[0]).exists():
                    broken.append(f"{path.relative_to(ROOT)}:{number}: {target}")
    assert not broken, "links to files that do not exist:\n" + "\n".join(broken)


if __name__ == "__main__":  # the child process of compose(): commands as JSON on stdin, results on stdout
    outcome = compose_in_this_process(json.load(sys.stdin))
    sys.stdout = sys.__stdout__
    print(json.dumps(outcome))
