"""The ``entl`` command line: a thin layer over each stage's Python API.

Each stage owns a ``cli`` module with ``add_parser(subparsers)``; the parser it adds sets
``func(args) -> int``. Stage modules are imported lazily so ``entl --help`` stays fast and a
stage's heavy imports (torch, MiniWorld) happen only when that stage runs.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from entl.errors import EntlError

# command name -> module that defines ``add_parser``
COMMANDS = {
    "collect": "entl.data.cli",
    "data": "entl.data.cli",
    "tokenizer": "entl.tokenizer.cli",
    "model": "entl.model.cli",
    "train": "entl.train.cli",
    "baseline": "entl.baselines.cli",
    "eval": "entl.eval.cli",
    "compare": "entl.eval.cli",
    "bench": "entl.bench.cli",
    "report": "entl.report.cli",
    "demo": "entl.report.cli",
    "study": "entl.study.cli",
}


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: what was wrong and what is valid, no usage dump."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


# commands whose --out is a directory (a tokenizer's --out is a file)
OUTPUT_DIRS = ("collect", "train", "baseline", "report", "demo", "study")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="entl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    seen = set()
    for module_name in COMMANDS.values():
        if module_name in seen:
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:  # a stage not built yet must not break the others
            if exc.name and exc.name.startswith(module_name):
                continue
            raise
        seen.add(module_name)
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from entl.runtime import keep_freed_memory

    keep_freed_memory()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        from entl.fileio import check_output_dir

        if args.command in OUTPUT_DIRS and getattr(args, "out", None):
            check_output_dir(args.out, "--out")
        if getattr(args, "maps", None):
            check_output_dir(args.maps, "--maps")
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `entl ... | head`: the reader left; stop quietly, as other tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
        return 141
    except (EntlError, ValueError, FileNotFoundError, FileExistsError) as exc:
        # Bad input reads as one line; ENTL_DEBUG=1 shows the traceback for bug reports.
        if os.environ.get("ENTL_DEBUG"):
            raise
        print(f"entl {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
