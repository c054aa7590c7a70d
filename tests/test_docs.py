"""The docs cannot drift from the CLI: every `meshformer ...` command line in a fenced code block of
README.md and docs/*.md is parsed by the real parser (a dry run: flags, choices and required
arguments checked, nothing executed), each alternative of `a|b` and `(A | B)` on its own; and the
README's block names every subcommand."""

import glob
import itertools
import os
import re
import shlex

import pytest

from meshformer_core import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = [os.path.join(ROOT, "README.md")] + sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))
# Placeholders that stand for numbers in the docs, and a value of the right type for each.
NUMBERS = {"N": "2", "S": "0.5", "PID": "1"}


def _command_lines(path):
    """(line number, text) of each `meshformer` command line in the fenced blocks of `path`;
    a line ending in a backslash, or followed by indented lines, continues on the next."""
    found, fenced, current = [], False, None
    with open(path, encoding="utf-8") as f:
        lines = f.read().splitlines()
    for number, line in enumerate(lines, 1):
        if line.startswith("```"):
            fenced, current = not fenced, None
            continue
        if not fenced:
            continue
        if current is not None and (line.startswith(" ") or found[-1][1].endswith("\\")):
            found[-1] = (found[-1][0], found[-1][1].rstrip("\\") + " " + line.strip())
            continue
        current = None
        if line.startswith("meshformer "):
            found.append((number, line))
            current = number
    return found


def _variants(text):
    """The argv lists a documented command stands for (module docstring)."""
    text = re.sub(r"\s#.*$", "", text)  # a trailing comment
    text = re.sub(r"\[[^\]]*\.\.\.\]", "", text)  # "[--progress ...]": flags said elsewhere
    text = re.sub(r"\s\.\.\.(?=\s|$)", "", text)  # "..." = more flags
    text = re.sub(r"\((?![^)]*\|)[^)]*\)", "", text)  # "(JSON on stdout)": a remark
    text = text.replace("[", "").replace("]", "")
    groups = re.split(r"\(([^)]*\|[^)]*)\)", text)  # (A | B | C): one of them
    choices = [[g] if k % 2 == 0 else [a.strip() for a in g.split("|")]
               for k, g in enumerate(groups)]
    for picked in itertools.product(*choices):
        words = shlex.split(" ".join(picked))
        options = [w.split("|") if "|" in w and not w.startswith("-") else [w] for w in words]
        for argv in itertools.product(*options):
            yield [NUMBERS.get(w, w) for w in argv[1:]]


def _documented():
    for path in DOCS:
        for number, line in _command_lines(path):
            for command in line.split(" ; "):
                if command.strip().startswith("meshformer "):
                    yield f"{os.path.relpath(path, ROOT)}:{number}", command.strip()


DOCUMENTED = list(_documented())


def test_the_docs_show_commands():
    assert len(DOCUMENTED) >= 20
    assert any(where.startswith("README.md") for where, _ in DOCUMENTED)


@pytest.mark.parametrize("where, command", DOCUMENTED, ids=[w for w, _ in DOCUMENTED])
def test_every_documented_command_line_parses(where, command, capsys):
    parser = cli.build_parser()
    for argv in _variants(command):
        try:
            args = parser.parse_args(argv)
        except SystemExit:
            pytest.fail(f"{where}: `{command}` (as {argv}) is refused by the CLI: "
                        f"{capsys.readouterr().err.strip().splitlines()[-1]}")
        assert args.handler is not None


def test_the_readme_names_every_subcommand():
    parser = cli.build_parser()
    subcommands = set(next(a for a in parser._actions if a.dest == "command").choices)
    shown = {word for where, command in DOCUMENTED if where.startswith("README.md")
             for word in next(_variants(command)) if word in subcommands}
    assert subcommands <= shown, f"not in README.md: {subcommands - shown}"
