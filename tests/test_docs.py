"""Every ``entl`` command in the README's and docs' bash blocks parses with today's CLI.

A renamed or removed option otherwise leaves the docs telling users to type a command that
fails. Parsing only: nothing runs.
"""

from __future__ import annotations

import pathlib
import re
import shlex

import pytest

from entl.cli import build_parser

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SEPARATORS = {"&&", "||", ";", "|", "&"}


def entl_commands(text: str) -> list[list[str]]:
    """The argv of each ``entl`` invocation in the text's ```bash blocks (after ``entl``)."""
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in re.sub(r"\\\n", " ", block).splitlines():
            lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
            lexer.whitespace_split, lexer.commenters = True, "#"
            segment: list[str] = []
            for token in [*lexer, ";"]:
                if token not in SEPARATORS:
                    segment.append(token)
                    continue
                while segment and re.fullmatch(r"\w+=\S*", segment[0]):  # VAR=value prefixes
                    segment.pop(0)
                if "entl" in segment and (segment[0] == "entl" or "-m" in segment):
                    commands.append(segment[segment.index("entl") + 1:])
                segment = []
    return commands


def test_the_extractor_finds_chained_and_continued_commands():
    text = ("```bash\nOMP_NUM_THREADS=1 entl train --data d \\\n  --out r  # note\n"
            "pip install -e . && entl demo; python -m entl eval --agent expert\n```\n"
            "```\nentl not-bash\n```\n")
    assert entl_commands(text) == [["train", "--data", "d", "--out", "r"], ["demo"],
                                   ["eval", "--agent", "expert"]]


CASES = [(doc.name, argv) for doc in DOCS for argv in entl_commands(doc.read_text())]


def test_the_docs_hold_commands():
    assert len(CASES) >= 20, "the README's bash blocks are not being read"


@pytest.mark.parametrize("doc,argv", CASES, ids=[f"{d}:{' '.join(a[:2])}" for d, a in CASES])
def test_documented_command_parses(doc, argv):
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        pytest.fail(f"{doc}: `entl {shlex.join(argv)}` does not parse (exit {exc.code})")
    assert callable(args.func)
