"""``entl bench NAME``: each benchmark lives beside the stage it measures.

A benchmark module defines ``add_arguments(parser)`` and ``run(args) -> dict``; the dict is
printed as JSON (``--json``) or as aligned ``key: value`` lines, with ``machine`` (``entl.machine``)
added: a rate means little without the CPU it was measured on.
"""

from __future__ import annotations

import importlib
import json

BENCHMARKS = {
    "sim": ("entl.envs.bench", "simulator, env and collection frames/s"),
    "tokenizer": ("entl.tokenizer.bench", "tokenizer encode/decode frames/s, fp32 vs bf16"),
    "train": ("entl.train.bench", "ENTL training step: frames/s, MFU, bf16 speed-up, divided vs joint attention"),
    "agent": ("entl.agent.bench", "streaming agent: cached vs recomputed step latency"),
}


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="run a benchmark and print JSON")
    bench_sub = p.add_subparsers(dest="bench", metavar="NAME", parser_class=type(p))
    bench_sub.required = True
    for name, (module_name, help_text) in BENCHMARKS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith("entl"):
                continue  # stage not built yet
            raise
        bp = bench_sub.add_parser(name, help=help_text)
        bp.add_argument("--json", action="store_true", help="print one JSON object")
        module.add_arguments(bp)
        bp.set_defaults(func=lambda args, m=module: _run(m, args))


def _run(module, args) -> int:
    from entl.machine import describe, summary

    result = {**module.run(args), "machine": describe()}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        width = max(map(len, result), default=0)
        for k, v in result.items():
            print(f"{k:<{width}}  {summary(v) if k == 'machine' else v}")
    return 0
