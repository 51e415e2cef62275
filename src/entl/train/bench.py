"""``entl bench train``: speed of an ENTL training step, MFU, bf16 vs fp32, divided vs joint attention.

* ``frames_per_s`` / ``tokens_per_s``: full training steps (forward, backward, clip, AdamW) on
  an ``example_batch`` under bf16 autocast; tokens are all N slots of a frame.
* ``peak_bf16_tflops``: the best of a few large bf16 matmuls in this process, measured right
  before and right after the timed steps (both use the same threads). On this kind of virtual
  machine one short burst can read 3× below another a few seconds apart, and an MFU against
  such a low reading would be far too high; ``peak_bf16_tflops_samples`` lists each burst's best.
* ``mfu``: the model's matmul FLOPs per step (``ENTL.flops_per_frame``) / step time / peak.
* ``bf16_speedup``: fp32 step time / bf16 step time (both eager).
* ``--compile``: the bf16 steps also run under ``torch.compile`` (as ``entl train --compile``);
  ``mfu``, ``frames_per_s`` and ``tokens_per_s`` are then the compiled step's, beside
  ``mfu_eager``, ``compile_speedup`` (eager / compiled step time) and ``compile_s``.
* ``joint_over_divided_time`` / ``_memory``: one bf16 training step at ``--joint-window``
  frames with every encoder layer attending jointly over all T·N tokens of the window
  (a block-causal mask, rotary time positions) vs the divided model, each measured in a
  fresh child process: median step time, and peak resident memory above the resident set
  before the timed steps (after a first step has allocated optimizer state).

On a CPU shared with other jobs, pass ``--threads 1``: OpenMP threads that spin-wait for a
descheduled sibling make multi-threaded steps up to 20× slower than one thread.
"""

from __future__ import annotations

import contextlib
import json
import resource
import statistics
import subprocess
import sys
import time

import torch

from entl.model import ENTL, ENTLConfig

# per preset: (batch, window) of the timed steps — big enough for steady matmuls, short to run
DEFAULT_SIZES = {"entl-tiny": (8, 16), "entl-10m": (8, 16), "entl-50m": (4, 50), "entl-100m": (1, 16)}


def add_arguments(p) -> None:
    p.add_argument("--preset", default="entl-tiny")
    p.add_argument("--batch-size", type=int, help="default: per preset")
    p.add_argument("--window", type=int, help="frames per window of the timed steps (default: per preset)")
    p.add_argument("--steps", type=int, default=3, help="timed steps per precision (after one warm-up)")
    p.add_argument("--joint-window", type=int, default=50, help="T of the divided vs joint comparison")
    p.add_argument("--joint-batch-size", type=int, default=1)
    p.add_argument("--no-fp32", action="store_true", help="skip the fp32 steps (no bf16_speedup)")
    p.add_argument("--no-joint", action="store_true", help="skip the divided vs joint comparison")
    p.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    p.add_argument("--compile", action="store_true", help="also time the step under torch.compile (minutes to compile)")


def peak_bf16_tflops(n: int = 2048, reps: int = 8) -> float:
    a = torch.randn(n, n, dtype=torch.bfloat16)
    b = torch.randn(n, n, dtype=torch.bfloat16)
    a @ b
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return 2 * n ** 3 / best / 1e12


def joint_encode(model: ENTL, x: torch.Tensor) -> torch.Tensor:
    """Every encoder layer attends over all T·N tokens: frame t sees frames < t fully and its
    own frame under the spatial group mask. The same weights as the divided encoder."""
    B, T, N, D = x.shape
    t = torch.arange(T, device=x.device).repeat_interleave(N)  # (T·N,) frame of each token
    mask = (t[:, None] > t[None, :]) | ((t[:, None] == t[None, :]) & model.spatial_mask.repeat(T, T))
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
    ctx = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if precision == "bf16" else contextlib.nullcontext

    def step():
        with ctx():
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


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def _peak_rss_bytes() -> int:
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) * 1024 for ln in f if ln.startswith("VmHWM:"))


def _reset_peak_rss() -> None:
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # Linux: reset VmHWM to the current RSS


def attention_child(preset: str, T: int, B: int, joint: bool, steps: int, threads: int | None) -> dict:
    """Run in a fresh process: median bf16 step time and peak RSS growth of divided/joint steps."""
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = ENTL(ENTLConfig.preset(preset, window=T))
    batch = ENTL.example_batch(model.config, B, T)
    step = _stepper(model, batch, "bf16", joint=joint)
    step()  # first step: optimizer state, kernel JIT buffers — not per-step memory
    before = _rss_bytes()
    _reset_peak_rss()
    seconds = time_steps(step, steps)
    return {"seconds": seconds, "peak_bytes": max(0, _peak_rss_bytes() - before)}


def _child(preset, T, B, joint, steps, threads) -> dict:
    code = ("import json, sys; from entl.runtime import keep_freed_memory; keep_freed_memory(); "
            "from entl.train.bench import attention_child; "
            f"print(json.dumps(attention_child({preset!r}, {T}, {B}, {joint}, {steps}, {threads!r})))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(args) -> dict:
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = ENTLConfig.preset(args.preset)
    B0, T0 = DEFAULT_SIZES.get(args.preset, (4, 16))
    B, T = args.batch_size or B0, args.window or T0
    torch.manual_seed(0)
    model = ENTL(ENTLConfig.preset(args.preset, window=max(T, cfg.window)))
    batch = ENTL.example_batch(model.config, B, T)
    flops = model.flops_per_frame(T) * B * T
    peaks = [peak_bf16_tflops()]
    t_bf16 = time_steps(_stepper(model, batch, "bf16"), args.steps)
    peaks.append(peak_bf16_tflops())
    peak = max(peaks)
    result = {
        "preset": args.preset, "params": model.param_counts()["params"], "batch_size": B, "window": T,
        "tokens_per_frame": model.layout.N, "threads": torch.get_num_threads(),
        "step_s_bf16": t_bf16,
        "frames_per_s": B * T / t_bf16,
        "tokens_per_s": B * T * model.layout.N / t_bf16,
        "achieved_tflops": flops / t_bf16 / 1e12,
        "peak_bf16_tflops": peak,
        "peak_bf16_tflops_samples": peaks,
        "mfu": flops / t_bf16 / (peak * 1e12),
    }
    if args.compile:
        torch.manual_seed(0)
        step = _stepper(ENTL(model.config), batch, "bf16", compiled=True)
        t = time.perf_counter()
        step()  # compiles
        compile_s = time.perf_counter() - t
        t_comp = time_steps(step, args.steps)
        result.update(compiled=True, step_s_bf16_eager=t_bf16, step_s_bf16=t_comp, compile_s=compile_s,
                      compile_speedup=t_bf16 / t_comp, mfu_eager=result["mfu"], frames_per_s=B * T / t_comp,
                      tokens_per_s=B * T * model.layout.N / t_comp, achieved_tflops=flops / t_comp / 1e12,
                      mfu=flops / t_comp / (peak * 1e12))
    if not args.no_fp32:
        torch.manual_seed(0)
        model32 = ENTL(model.config)
        t_fp32 = time_steps(_stepper(model32, batch, "fp32"), max(1, args.steps - 1))
        result.update(step_s_fp32=t_fp32, bf16_speedup=t_fp32 / t_bf16)
    if not args.no_joint:
        Tj, Bj = args.joint_window, args.joint_batch_size
        div = _child(args.preset, Tj, Bj, False, 2, args.threads)
        joint = _child(args.preset, Tj, Bj, True, 2, args.threads)
        result.update(joint_window=Tj, joint_batch_size=Bj,
                      divided_step_s=div["seconds"], joint_step_s=joint["seconds"],
                      divided_peak_mib=div["peak_bytes"] / 2 ** 20, joint_peak_mib=joint["peak_bytes"] / 2 ** 20,
                      joint_over_divided_time=joint["seconds"] / div["seconds"],
                      joint_over_divided_memory=joint["peak_bytes"] / max(1, div["peak_bytes"]))
    return result
