"""``entl bench train``: speed of an ENTL training step, MFU, bf16 vs fp32, divided vs joint attention.

* ``precision``: of the timed steps (on the CPU), ``--precision`` resolved as ``entl train``
  resolves it for the CPU (``auto``: bf16 where it runs natively, else fp32).
* ``frames_per_s`` / ``tokens_per_s``: full training steps (forward, backward, clip, AdamW) on
  an ``example_batch`` in that precision (bf16: autocast); tokens are all N slots of a frame.
* ``peak_bf16_tflops`` (``peak_fp32_tflops`` for fp32 steps): the best sustained rate of large
  matmuls of that dtype in this process: back-to-back 2048² matmuls for half a second, once
  before the timed steps and once after each round of them (same threads), and the best of
  those windows. On this kind of virtual machine the rate moves by 2× within seconds as the
  host's load moves, so the windows are interleaved with the steps they are compared with;
  ``peak_*_tflops_samples`` lists each window's rate (where bf16 is emulated and asked for,
  both dtypes' windows use 512² matmuls: a 2048² one would take ~20 s). ``peak_*_tflops_burst`` is the fastest
  single matmul seen (milliseconds; up to 3× the sustained rate here, a rate no step keeps).
* ``mfu``: the model's matmul FLOPs per step (``ENTL.flops_per_frame``) / step time / peak;
  ``mfu_burst`` the same against the burst rate.
* ``bf16_speedup``: fp32 step time / bf16 step time (both eager), the two precisions' steps
  taken in turn (bf16, fp32, bf16, ...) so that both see the same load. Where bf16 is emulated
  (``bf16_native`` false) bf16 steps run tens of times slower than fp32 and are not timed;
  ``bf16_matmul_speedup``, from one small matmul per dtype, is always there; where both are
  timed, ``bf16_matmul_speedup_sustained`` is the ratio of the two dtypes' peaks (the other
  dtype's windows are taken beside the first's), the most a matmul-bound step could gain.
* ``--compile``: the steps also run under ``torch.compile`` (as ``entl train --compile``);
  ``mfu``, ``frames_per_s`` and ``tokens_per_s`` are then the compiled step's, beside
  ``mfu_eager``, ``mfu_burst_eager``, ``compile_speedup`` (eager / compiled step time) and
  ``compile_s`` (the peak windows stay those taken around the eager steps).
* ``joint_over_divided_time`` / ``_memory``: one training step at ``--joint-window``
  frames, in the same precision, with every encoder layer attending jointly over all T·N
  tokens of the window (block-causal, the group mask across frames, rotary time positions) vs the divided model, each
  measured in a fresh child process: median step time, and peak resident memory above the
  resident set before the timed steps (after a first step has allocated optimizer state).

On a CPU shared with other jobs, pass ``--threads 1``: OpenMP threads that spin-wait for a
descheduled sibling make multi-threaded steps up to 20× slower than one thread.
"""

from __future__ import annotations

import json
import resource
import statistics
import subprocess
import sys
import time

import torch

from entl.errors import EntlError, positive_int
from entl.model import ENTL, ENTLConfig
from entl.precision import PRECISION_HELP, PRECISIONS, autocast, native_bf16, resolve_precision

# per preset: (batch, window) of the timed steps — big enough for steady matmuls, short to run
DEFAULT_SIZES = {"entl-tiny": (8, 16), "entl-10m": (8, 16), "entl-50m": (4, 50), "entl-100m": (1, 16)}


def add_arguments(p) -> None:
    p.add_argument("--preset", default="entl-tiny")
    p.add_argument("--batch-size", type=positive_int, help="default: per preset")
    p.add_argument("--window", type=positive_int, help="frames per window of the timed steps (default: per preset)")
    p.add_argument("--steps", type=positive_int, default=3, help="timed steps per precision (after one warm-up)")
    p.add_argument("--joint-window", type=positive_int, default=50, help="T of the divided vs joint comparison")
    p.add_argument("--joint-batch-size", type=positive_int, default=1)
    p.add_argument("--precision", default="auto", choices=PRECISIONS, help=PRECISION_HELP)
    p.add_argument("--no-compare", "--no-fp32", dest="no_compare", action="store_true",
                   help="skip the steps in the other precision (no bf16_speedup)")
    p.add_argument("--no-joint", action="store_true", help="skip the divided vs joint comparison")
    p.add_argument("--threads", type=positive_int, help="torch threads (default: torch's choice)")
    p.add_argument("--compile", action="store_true", help="also time the step under torch.compile (minutes to compile)")


DTYPES = {"bf16": torch.bfloat16, "fp32": torch.float32}


def matmul_window(precision: str = "bf16", n: int = 2048, seconds: float = 0.5) -> tuple[float, float]:
    """Back-to-back n² matmuls for ``seconds``: (sustained TFLOP/s, fastest single one's TFLOP/s)."""
    a = torch.randn(n, n, dtype=DTYPES[precision])
    b = torch.randn(n, n, dtype=DTYPES[precision])
    a @ b
    count, best = 0, float("inf")
    start = time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds or count == 0:
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
        count += 1
    flops = 2 * n ** 3
    return flops * count / elapsed / 1e12, flops / best / 1e12


def joint_encode(model: ENTL, x: torch.Tensor) -> torch.Tensor:
    """Every encoder layer attends over all T·N tokens of frames ≤ t, under the spatial group
    mask across frames as within one: a token reads the groups its own may read, as in the
    divided model (where no slot but the goal's ever sees a goal). The same weights as the
    divided encoder, and as dense a masked matmul as attending to everything."""
    B, T, N, D = x.shape
    t = torch.arange(T, device=x.device).repeat_interleave(N)  # (T·N,) frame of each token
    mask = (t[:, None] >= t[None, :]) & model.spatial_mask.repeat(T, T)
    if not model.config.goal_history:  # goal slots read no other frame's goal slots
        goal = torch.zeros(N, dtype=torch.bool, device=x.device)
        goal[model.layout.goal_slots] = True
        goal = goal.repeat(T)
        mask &= ~(goal[:, None] & goal[None, :] & (t[:, None] != t[None, :]))
    h = x.reshape(B, T * N, D)
    for block in model.encoder:
        if block.temporal:
            q, k, v = block.attn.qkv_heads(block.ln1(h), t)
            h = h + block.attn.attend(q, k, v, mask=mask)
            h = h + block.mlp(block.ln2(h))
        else:
            h = block(h, mask=mask)
    return model.ln_enc(h.view(B, T, N, D))


def _stepper(model: ENTL, batch: dict, precision: str, joint: bool = False, compiled: bool = False):
    opt = model.configure_optimizer(1e-4)
    forward = torch.compile(model) if compiled else model
    device = next(model.parameters()).device

    def step():
        with autocast(device, precision):
            if joint:
                logits = model.heads(joint_encode(model, model.embed(batch)))
                losses = model.losses(logits, batch)
                loss = sum(losses.values())
            else:
                loss = forward(batch).loss
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        opt.zero_grad(set_to_none=True)

    return step


def time_steps(step, n: int) -> float:
    step()  # warm-up: allocations, oneDNN kernel selection
    times = []
    for _ in range(n):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def time_interleaved(steps: dict, n: int, between) -> dict:
    """Median step time of each named step, taken in turn n times (after one warm-up each);
    ``between()`` runs before the first round and after each."""
    for step in steps.values():
        step()
    times = {name: [] for name in steps}
    between()
    for _ in range(n):
        for name, step in steps.items():
            t = time.perf_counter()
            step()
            times[name].append(time.perf_counter() - t)
        between()
    return {name: statistics.median(ts) for name, ts in times.items()}


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def _peak_rss_bytes() -> int:
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) * 1024 for ln in f if ln.startswith("VmHWM:"))


def _reset_peak_rss() -> None:
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # Linux: reset VmHWM to the current RSS


def attention_child(preset: str, T: int, B: int, joint: bool, steps: int, threads: int | None,
                    precision: str = "bf16") -> dict:
    """Run in a fresh process: the peak memory of one divided/joint step (activations, gradients,
    temporaries: its peak resident memory above the model and optimizer state it starts from),
    then its median step time."""
    from entl.runtime import keep_freed_memory, return_freed_memory

    if threads:
        torch.set_num_threads(threads)
    # Memory first, with freed blocks returned to the kernel: where malloc keeps them (as for
    # training), the first step's activations stay resident and a later step's peak shows only
    # what it needed beyond them, which is allocator noise, not the step's memory.
    return_freed_memory()
    torch.manual_seed(0)
    model = ENTL(ENTLConfig.preset(preset, window=T))
    batch = ENTL.example_batch(model.config, B, T)
    step = _stepper(model, batch, precision, joint=joint)
    step()  # first step: optimizer state, kernel JIT buffers — not per-step memory
    before = _rss_bytes()
    _reset_peak_rss()
    step()
    peak = max(0, _peak_rss_bytes() - before)
    keep_freed_memory()  # then time the steps as training runs them
    return {"seconds": time_steps(step, steps), "peak_bytes": peak}


def _child(preset, T, B, joint, steps, threads, precision) -> dict:
    code = ("import json, sys; from entl.train.bench import attention_child; "
            f"print(json.dumps(attention_child({preset!r}, {T}, {B}, {joint}, {steps}, {threads!r}, {precision!r})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if out.returncode:  # killed for memory (-9), or an error: say which, with the child's own words
        tail = " | ".join(out.stderr.strip().splitlines()[-3:]) or "no output"
        raise EntlError(f"the {'joint' if joint else 'divided'} attention step at T = {T}, batch {B} failed "
                        f"(exit {out.returncode}: {tail}); try a smaller --joint-window or --no-joint")
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(args) -> dict:
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = ENTLConfig.preset(args.preset)
    B0, T0 = DEFAULT_SIZES.get(args.preset, (4, 16))
    B = B0 if args.batch_size is None else args.batch_size
    T = T0 if args.window is None else args.window
    prec = resolve_precision(args.precision, "cpu")
    other = "fp32" if prec == "bf16" else "bf16"
    native = native_bf16("cpu")
    torch.manual_seed(0)
    model = ENTL(ENTLConfig.preset(args.preset, window=max(T, cfg.window)))
    batch = ENTL.example_batch(model.config, B, T)
    flops = model.flops_per_frame(T) * B * T
    n = 2048 if native or prec == "fp32" else 512  # an emulated bf16 matmul of 2048² takes ~20 s
    steppers = {prec: _stepper(model, batch, prec)}
    if not args.no_compare and (native or other == "fp32"):
        torch.manual_seed(0)
        steppers[other] = _stepper(ENTL(model.config), batch, other)
    windows = {p: [] for p in steppers}

    def measure_peaks():
        for p in steppers:
            windows[p].append(matmul_window(p, n))

    times = time_interleaved(steppers, args.steps, measure_peaks)
    t_main = times[prec]
    peaks = [w[0] for w in windows[prec]]
    peak, burst = max(peaks), max(w[1] for w in windows[prec])
    result = {
        "preset": args.preset, "params": model.param_counts()["params"], "batch_size": B, "window": T,
        "tokens_per_frame": model.layout.N, "threads": torch.get_num_threads(),
        "precision": prec, "bf16_native": native,
        f"step_s_{prec}": t_main,
        "frames_per_s": B * T / t_main,
        "tokens_per_s": B * T * model.layout.N / t_main,
        "achieved_tflops": flops / t_main / 1e12,
        f"peak_{prec}_tflops": peak,
        f"peak_{prec}_tflops_samples": peaks,
        f"peak_{prec}_tflops_burst": burst,
        "mfu": flops / t_main / (peak * 1e12),
        "mfu_burst": flops / t_main / (burst * 1e12),
        # small enough to take a second where bf16 is emulated
        "bf16_matmul_speedup": matmul_window("bf16", 512, 0.05)[1] / matmul_window("fp32", 512, 0.05)[1],
    }
    if other in times:
        sustained = {p: max(w[0] for w in windows[p]) for p in windows}
        result.update({f"step_s_{other}": times[other], "bf16_speedup": times["fp32"] / times["bf16"],
                       f"peak_{other}_tflops": sustained[other],
                       "bf16_matmul_speedup_sustained": sustained["bf16"] / sustained["fp32"]})
    if args.compile:
        torch.manual_seed(0)
        step = _stepper(ENTL(model.config), batch, prec, compiled=True)
        t = time.perf_counter()
        step()  # compiles
        compile_s = time.perf_counter() - t
        t_comp = time_steps(step, args.steps)
        result.update({"compiled": True, f"step_s_{prec}_eager": t_main, f"step_s_{prec}": t_comp,
                       "compile_s": compile_s, "compile_speedup": t_main / t_comp, "mfu_eager": result["mfu"],
                       "frames_per_s": B * T / t_comp, "tokens_per_s": B * T * model.layout.N / t_comp,
                       "achieved_tflops": flops / t_comp / 1e12, "mfu": flops / t_comp / (peak * 1e12),
                       "mfu_burst_eager": result["mfu_burst"], "mfu_burst": flops / t_comp / (burst * 1e12)})
    if not args.no_joint:
        Tj, Bj = args.joint_window, args.joint_batch_size
        div = _child(args.preset, Tj, Bj, False, 2, args.threads, prec)
        joint = _child(args.preset, Tj, Bj, True, 2, args.threads, prec)
        result.update(joint_window=Tj, joint_batch_size=Bj,
                      divided_step_s=div["seconds"], joint_step_s=joint["seconds"],
                      divided_peak_mib=div["peak_bytes"] / 2 ** 20, joint_peak_mib=joint["peak_bytes"] / 2 ** 20,
                      joint_over_divided_time=joint["seconds"] / div["seconds"],
                      joint_over_divided_memory=joint["peak_bytes"] / max(1, div["peak_bytes"]))
    return result
