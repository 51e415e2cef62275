"""``entl bench NAME``: each benchmark lives beside the stage it measures.

A benchmark module defines ``add_arguments(parser)`` and ``run(args) -> dict``; the dict is
printed as JSON (``--json``) or as aligned ``key  value`` lines, with ``machine`` (``entl.machine``)
added: a rate means little without the CPU it was measured on.
"""

from __future__ import annotations

import importlib
from functools import partial

from entl.fileio import to_json

BENCHMARKS = {
    "sim": ("entl.envs.bench", "simulator, env and collection frames/s"),
    "tokenizer": ("entl.tokenizer.bench", "tokenizer encode/decode frames/s, fp32 vs bf16"),
    "train": ("entl.train.bench", "ENTL training step: frames/s, MFU, bf16 speed-up, divided vs joint attention"),
    "agent": ("entl.agent.bench", "streaming agent: cached vs recomputed step latency"),
}


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="run a benchmark and print its figures (JSON with --json)")
    bench_sub = p.add_subparsers(dest="bench", metavar="NAME", parser_class=_lazy_parser(type(p)))
    bench_sub.required = True
    for name, (module_name, help_text) in BENCHMARKS.items():
        bench_sub.add_parser(name, help=help_text).setup = partial(_add_arguments, module_name)


def _lazy_parser(base):
    """``base`` whose arguments are added when it is first used (to parse, or for ``--help``): a
    benchmark module imports torch or MiniWorld, seconds that ``entl --help`` should not pay."""

    class LazyParser(base):
        setup = None

        def _set_up(self):
            if self.setup is not None:
                setup, self.setup = self.setup, None
                setup(self)

        def parse_known_args(self, args=None, namespace=None):
            self._set_up()
            return super().parse_known_args(args, namespace)

        def format_help(self):
            self._set_up()
            return super().format_help()

    return LazyParser


def _add_arguments(module_name: str, parser) -> None:
    module = importlib.import_module(module_name)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    module.add_arguments(parser)
    parser.set_defaults(func=lambda args: _run(module, args))


def _run(module, args) -> int:
    from entl.machine import describe, summary

    # every option it ran with: sizes, repeats and inputs change the figures as much as the machine
    options = {k: v for k, v in sorted(vars(args).items()) if k not in ("func", "json", "command", "bench")
               and not callable(v)}
    result = {**module.run(args), "options": options, "machine": describe()}
    if args.json:
        print(to_json(result))
    else:
        width = max(map(len, result), default=0)
        for k, v in result.items():
            print(f"{k:<{width}}  {summary(v) if k == 'machine' else v}")
    return 0
