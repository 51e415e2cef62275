"""CLI: one-line errors that list valid values; ``python -m entl`` is the same program."""

import subprocess
import sys


def run(*args):
    return subprocess.run([sys.executable, "-m", "entl", *args], capture_output=True, text=True)


def test_unknown_task_is_one_line_listing_valid():
    r = run("eval", "--agent", "random", "--task", "bogus")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pointnav" in lines[0] and "objectnav" in lines[0]
    r = run("eval", "--agent", "random", "--task", "localization", "--maps", "maps")
    assert r.returncode == 2 and "--maps draws navigation episodes" in r.stderr


def test_unknown_split_and_missing_dataset():
    r = run("eval", "--agent", "random", "--task", "pointnav", "--split", "train")
    assert r.returncode == 2 and "val, shift" in r.stderr
    r = run("data", "info", "/nonexistent/ds")
    assert r.returncode == 2 and "entl collect" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_help_lists_stages():
    r = run("--help")
    assert r.returncode == 0 and "collect" in r.stdout and "eval" in r.stdout


def test_parsing_the_command_line_imports_no_heavy_library():
    """`entl --help` and argument errors answer at once: torch, SciPy, zarr and MiniWorld are
    imported by the commands that use them, not by the parser (a benchmark's own options too)."""
    code = ("import sys; from entl.cli import build_parser; p = build_parser(); "
            "p.parse_args(['collect', '--split', 'train', '--frames', '5', '--out', 'x']); "
            "print(sorted(m for m in ('torch', 'scipy', 'zarr', 'miniworld', 'pyglet') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stderr
    r = run("bench", "train", "--help")  # a benchmark's options are still there when asked for
    assert r.returncode == 0 and "--preset" in r.stdout and "--joint-window" in r.stdout


def test_demo_options_cover_its_config(monkeypatch):
    """Every DemoConfig field is a `entl demo` option, and the options reach the config."""
    from entl.cli import main
    from entl.report import demo

    seen = {}
    monkeypatch.setattr(demo, "run_demo", lambda cfg: seen.setdefault("cfg", cfg))
    assert main(["demo", "--out", "/tmp/x", "--perturb", "0.1", "--noise", "stochastic", "--train-frames", "5",
                 "--keep-clear", "0"]) == 0
    cfg = seen["cfg"]
    assert (cfg.out, cfg.perturb, cfg.noise, cfg.train_frames, cfg.keep_clear) == ("/tmp/x", 0.1, "stochastic", 5, 0.0)
    assert cfg.workers == demo.DemoConfig().workers


def test_a_closed_pipe_ends_quietly():
    # `entl ... | head`: the reader is gone before the output is written
    code = ("import os, sys\n"
            "r, w = os.pipe(); os.close(r); os.dup2(w, 1)\n"
            "from entl.cli import main\n"
            "sys.exit(main(['model', 'info', '--preset', 'entl-tiny', '--json']))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 141 and "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr
