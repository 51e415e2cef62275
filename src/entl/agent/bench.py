"""``entl bench agent``: per-step latency of the streaming agent vs recomputing without a cache.

A randomly initialised model of the chosen preset (weights perturbed so temporal attention
matters) streams ``max(ts)`` frames. At each t in ``ts`` it times:

* ``cached_ms_t{t}``: the cached step (the new frame's slot groups, once each);
* ``recompute_ms_t{t}``: the same step without a cache, as such an agent must take it
  (:meth:`StreamingPolicy.recompute_step`: one forward over the whole history for the pose,
  a second for the action); ``speedup_t{t}`` is their ratio;
* ``full_forward_ms_t{t}``: one forward over the history with every head at every frame
  (:meth:`StreamingPolicy.recompute`, the reference of the equality checks).

``max_abs_diff`` is the largest difference between the cached step's pose, action and
next-frame logits and both references over every measured step.
"""

from __future__ import annotations

import numpy as np
import torch

from entl.bench import best_time
from entl.errors import positive_int, positive_int_list


def add_arguments(parser) -> None:
    parser.add_argument("--preset", default="entl-tiny")
    parser.add_argument("--ts", type=positive_int_list, default="10,50,200,500",
                        help="steps at which to time (comma-separated, each ≥ 1)")
    parser.add_argument("--repeats", type=positive_int, default=20, help="timed repeats per measurement (best is kept)")
    parser.add_argument("--threads", type=positive_int, default=1,
                        help="torch threads (one frame per step: 1 is fastest)")


def run(args) -> dict:
    from entl.agent import StreamingPolicy
    from entl.model import ENTL, ENTLConfig
    from entl.model import tokens as tk

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = ENTLConfig.preset(args.preset)
    model = ENTL(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.02)
    policy = StreamingPolicy(model)
    policy.reset(tk.pointnav_goal(np.array([3.0, 1.0])))
    ts = args.ts
    rng = np.random.default_rng(0)
    out, worst = {"preset": args.preset, "window": cfg.window, "threads": torch.get_num_threads()}, 0.0
    for t in range(1, ts[-1] + 1):
        img = rng.integers(0, cfg.vocab_size, cfg.image_tokens)
        if t in ts:
            state = policy.snapshot()

            def cached():
                policy.restore(state)
                policy.step(img)

            step_s = best_time(cached, args.repeats, warmup=False)
            recompute_s = best_time(policy.recompute_step, max(1, args.repeats // 4), warmup=False)
            full_s = best_time(policy.recompute, max(1, args.repeats // 4), warmup=False)
            ref, ref_step = policy.recompute(), policy.recompute_step()
            ours = policy.last
            worst = max(worst, float((ref["action"] - ours["action_logits"]).abs().max()),
                        float((ref_step["action"] - ours["action_logits"]).abs().max()),
                        float((ref["frame"] - policy.next_frame_logits()).abs().max()))
            if "pose_logits" in ours:  # x and y (θ's padding is -inf)
                worst = max(worst, float((ref_step["pose"][:2] - ours["pose_logits"][:2]).abs().max()),
                            float((ref["pose"][:2] - ours["pose_logits"][:2]).abs().max()))
            out[f"cached_ms_t{t}"] = round(step_s * 1e3, 3)
            out[f"recompute_ms_t{t}"] = round(recompute_s * 1e3, 3)
            out[f"full_forward_ms_t{t}"] = round(full_s * 1e3, 3)
            out[f"speedup_t{t}"] = round(recompute_s / step_s, 2)
        else:
            policy.step(img)
    out[f"latency_ratio_t{ts[-1]}_t{ts[0]}"] = round(out[f"cached_ms_t{ts[-1]}"] / out[f"cached_ms_t{ts[0]}"], 3)
    out["max_abs_diff"] = worst
    return out
