"""Future-frame prediction: SSIM of decoded predictions against the frames that came next.

On held-out expert trajectories the agent (true pose, expert actions) watches ``context``
frames, then predicts the next frame's tokens for the action taken:

* ``ssim_1step``: the frame right after the context;
* ``ssim_5step_reseed``: mean over 5 steps, each predicted from true frames (reseeded);
* ``ssim_5step_noreseed``: mean over 5 steps, each predicted from the model's own previous
  predictions (an open-loop rollout).

Beside them, on the same frames: ``repeat_last_ssim`` (the last true frame, raw, as the paper
reports), ``repeat_last_tokenized_ssim`` (decode(encode(last frame)): what copying scores
after the tokenizer, the fair baseline), ``tokenizer_ssim`` (decode(encode(true next frame)):
the ceiling), and token accuracy of the prediction vs copying the last frame's tokens. Over 5
steps each copy baseline comes twice, as each rollout has it (:func:`repeat_last_ssim_steps`):
``..._5step`` copies the last context frame to all five (open loop), ``..._5step_reseed`` copies
at each step the true frame the reseeded model was just given.
"""

from __future__ import annotations

import numpy as np

from entl.tokenizer.metrics import ssim_per_image

HORIZON = 5


def repeat_last_ssim_steps(frames: np.ndarray, c: int, horizon: int = HORIZON) -> tuple[np.ndarray, np.ndarray]:
    """SSIM per step of copying a frame forward, against ``frames[c+1 .. c+horizon]``: open loop
    (``frames[c]`` for every step, all an open-loop model has) and reseeded (``frames[c+k]`` for
    step k+1, the frame a reseeded model has just been given)."""
    target = frames[c + 1:c + 1 + horizon]
    open_loop = ssim_per_image(np.repeat(frames[c][None], horizon, 0), target)
    return open_loop, ssim_per_image(frames[c:c + horizon], target)


def copy_baselines(rgb: np.ndarray, recon: np.ndarray, c: int, horizon: int = HORIZON) -> dict:
    """SSIM per step k = 1..``horizon`` against the true ``rgb[c+k]`` of the copy baselines and the
    ceiling, ``recon`` being decode(encode(``rgb``)): ``rep`` / ``rep_reseed`` copy the raw frame
    (:func:`repeat_last_ssim_steps`), ``rep_tok`` / ``rep_tok_reseed`` its reconstruction
    (``recon[c]`` open loop, ``recon[c+k-1]`` reseeded), ``ceil`` the next frame's own
    reconstruction ``recon[c+k]``."""
    target = rgb[c + 1:c + 1 + horizon]
    rep, rep_reseed = repeat_last_ssim_steps(rgb, c, horizon)
    return {"rep": rep, "rep_reseed": rep_reseed,
            "rep_tok": ssim_per_image(np.repeat(recon[c][None], horizon, 0), target),
            "rep_tok_reseed": ssim_per_image(recon[c:c + horizon], target),
            "ceil": ssim_per_image(recon[c + 1:c + 1 + horizon], target)}


def evaluate_frames(agent, split: str = "val", episodes: int = 20, seed: int = 0, context: int = 8,
                    progress: bool = True, keep_examples: int = 4, resolution: int | None = None) -> dict:
    """``resolution``: of the rendered tours (default: the agent's tokenizer's)."""
    from tqdm import tqdm

    from entl.eval.metrics import mean_ci
    from entl.eval.trajectories import expert_trajectories
    from entl.model import tokens as tk

    tok = agent.tokenizer
    policy = agent.policy
    rows = {k: [] for k in ("pred1", "rep1", "rep1_tok", "ceil1", "acc1", "copy_acc1",
                            "reseed", "noreseed", "rep5", "rep5_tok", "rep5_reseed", "rep5_tok_reseed", "ceil5")}
    examples = []
    trajs = expert_trajectories("frames", split, episodes, context + HORIZON, seed=seed,
                                resolution=resolution or tok.resolution)
    for traj in tqdm(trajs, total=episodes, desc=f"eval frames/{split}", unit="traj", disable=not progress):
        rgb, act = traj["rgb"], traj["action"]
        true_tokens = tok.encode(rgb).reshape(len(rgb), -1)                 # (T, S)
        feats = agent.frame_features(rgb)                                   # (T, S, F) or None
        fe = (lambda t: None) if feats is None else (lambda t: feats[t])
        motion = policy.model.config.reads_rgb  # a model that also reads the pixels
        px = (lambda t: rgb[t]) if motion else (lambda t: None)
        recon = tok.decode(true_tokens.view(len(rgb), *tok.grid))           # (T, H, W, 3)
        pose = tk.pose_tokens(traj["pose"])
        policy.reset(tk.no_goal())
        for t in range(context):
            policy.step(true_tokens[t], pose[t], int(act[t]), fe(t), rgb=px(t))
        c = context - 1                                                     # last context frame
        snapshot = policy.snapshot()
        # reseeded: true frames every step
        pred_reseed = []
        for k in range(HORIZON):
            if k:
                policy.step(true_tokens[c + k], pose[c + k], int(act[c + k]), fe(c + k), rgb=px(c + k))
            pred_reseed.append(policy.next_frame_tokens())
        # open loop: own predictions as the next frames' tokens (and, decoded, as their pixels)
        policy.restore(snapshot)
        pred_open = [pred_reseed[0]]
        for k in range(1, HORIZON):
            seen = tok.decode(pred_open[-1].view(1, *tok.grid))[0] if motion else None
            policy.step(pred_open[-1], pose[c + k], int(act[c + k]), rgb=seen)
            pred_open.append(policy.next_frame_tokens())
        grid = tok.grid
        dec_reseed = tok.decode(np.stack([p.numpy() for p in pred_reseed]).reshape(HORIZON, *grid))
        dec_open = tok.decode(np.stack([p.numpy() for p in pred_open]).reshape(HORIZON, *grid))
        target = rgb[c + 1:c + 1 + HORIZON]
        s_re = ssim_per_image(dec_reseed, target)
        rows["pred1"].append(s_re[0])
        rows["reseed"].append(s_re.mean())
        rows["noreseed"].append(ssim_per_image(dec_open, target).mean())
        base = copy_baselines(rgb, recon, c)
        for one, five, key in (("rep1", "rep5", "rep"), ("rep1_tok", "rep5_tok", "rep_tok"), ("ceil1", "ceil5", "ceil")):
            rows[one].append(base[key][0])            # 1 step
            rows[five].append(base[key].mean())       # the mean over the 5 steps
        rows["rep5_reseed"].append(base["rep_reseed"].mean())
        rows["rep5_tok_reseed"].append(base["rep_tok_reseed"].mean())
        rows["acc1"].append(float((pred_reseed[0] == true_tokens[c + 1]).float().mean()))
        rows["copy_acc1"].append(float((true_tokens[c] == true_tokens[c + 1]).float().mean()))
        if len(examples) < keep_examples:
            examples.append({"context": rgb[c], "truth": target, "pred_reseed": dec_reseed, "pred_noreseed": dec_open})
    out = {"task": "frames", "split": split, "noise": "none",  # the expert's trajectories, noise-free
           "seed": seed, "episodes": len(rows["pred1"]), "context": context, "horizon": HORIZON,
           "agent": getattr(agent, "name", "agent"), "agent_source": getattr(agent, "source", None),
           "decode_precision": tok.precision}
    names = {"pred1": "ssim_1step", "reseed": "ssim_5step_reseed", "noreseed": "ssim_5step_noreseed",
             "rep1": "repeat_last_ssim", "rep1_tok": "repeat_last_tokenized_ssim", "ceil1": "tokenizer_ssim",
             "rep5": "repeat_last_ssim_5step", "rep5_tok": "repeat_last_tokenized_ssim_5step",
             "rep5_reseed": "repeat_last_ssim_5step_reseed", "rep5_tok_reseed": "repeat_last_tokenized_ssim_5step_reseed",
             "ceil5": "tokenizer_ssim_5step", "acc1": "token_accuracy_1step", "copy_acc1": "copy_last_token_accuracy"}
    for k, name in names.items():
        m, ci = mean_ci(rows[k])
        out[name], out[name + "_ci95"] = float(m), float(ci)
    out["examples"] = examples  # arrays, for the report; dropped from JSON
    return out
