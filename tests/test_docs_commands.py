"""Every ``hil`` command the README and docs/ show is one hil's own parser accepts: a renamed
or removed flag, subcommand or choice fails here, not in a reader's terminal.

Command lines in code blocks (joined across ``\\`` continuations) are parsed whole; a
synopsis (``[--side left|right]``) and a command named in the prose (```hil replay
--only```) must name a real subcommand and only its real flags. The command lines are also
run, each one: tests/test_docs_run.py."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

from hil.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SHELL_OPERATORS = re.compile(r"\s(?:\|\|?|&&|;|&|>>?|<|2>)(?:\s|$)")
COMMAND_LINE = re.compile(r"^(?:\$\s+)?(?:[A-Z_]+=\S+\s+)*(?:\S*/)?(hil\s+[a-z].*)$")
MENTION = re.compile(r"^(?:\S*/)?(hil\s+[a-z][a-z-]*\b.*)$")


def _scan() -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    lines, mentions = [], []
    for path in DOCS:
        fenced, pending, start = False, "", ""
        for number, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            where = f"{path.relative_to(ROOT)}:{number}"
            if raw.lstrip().startswith("```"):
                fenced, pending = not fenced, ""
                continue
            if fenced:
                text = raw.split(" #")[0].rstrip()
                if pending:
                    text = pending + " " + text.strip()
                elif not COMMAND_LINE.match(text.strip()):
                    continue
                else:
                    start = where
                if text.endswith("\\"):
                    pending = text[:-1].rstrip()
                    continue
                pending = ""
                m = COMMAND_LINE.match(text.strip())
                if m:
                    cmd = SHELL_OPERATORS.split(m.group(1))[0].strip()
                    (mentions if "[--" in cmd else lines).append((start, cmd))
            else:
                for text in re.findall(r"`([^`]+)`", raw):
                    m = MENTION.match(text.strip())
                    if m:
                        mentions.append((where, SHELL_OPERATORS.split(m.group(1))[0].strip()))
    return lines, mentions


LINES, MENTIONS = _scan()


def _subparser(name: str) -> argparse.ArgumentParser | None:
    for action in build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices.get(name)
    return None


def test_the_docs_show_commands_at_all():
    assert len(LINES) > 60 and len(MENTIONS) > 60
    shown = {shlex.split(c)[1] for _, c in LINES}
    assert {"run", "ecu", "loop", "replay", "record", "convert", "eval", "train", "bench",
            "demo"} <= shown


@pytest.mark.parametrize("where, command", LINES, ids=[w for w, _ in LINES])
def test_every_command_line_in_the_docs_parses(where, command):
    try:
        argv = shlex.split(command)[1:]
    except ValueError as exc:
        pytest.fail(f"{where}: {command!r} is not a shell command line: {exc}")
    try:
        args = build_parser().parse_args(argv)
    except SystemExit:
        pytest.fail(f"{where}: `{command}` is refused by hil's parser")
    assert args.command == argv[0]


@pytest.mark.parametrize("where, command", MENTIONS, ids=[w for w, _ in MENTIONS])
def test_every_command_the_docs_name_exists_with_its_flags(where, command):
    name = re.split(r"[\s)]", command.split(maxsplit=1)[1])[0].rstrip(":,.")
    sub = _subparser(name)
    assert sub is not None, f"{where}: `{command}` names no hil subcommand {name!r}"
    for flag in re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", command):
        assert flag in sub._option_string_actions, f"{where}: hil {name} has no {flag}"


def test_the_checks_do_refuse_a_stale_command():
    with pytest.raises(pytest.fail.Exception):
        test_every_command_line_in_the_docs_parses("x", "hil run --no-such-flag")
    with pytest.raises(pytest.fail.Exception):
        test_every_command_line_in_the_docs_parses("x", "hil bench nosuchcase")
    with pytest.raises(AssertionError):
        test_every_command_the_docs_name_exists_with_its_flags("x", "hil replay --no-such")
    with pytest.raises(AssertionError):
        test_every_command_the_docs_name_exists_with_its_flags("x", "hil nosuch")
