"""ENTL model (DESIGN §4–5): pose/action/goal tokens, ``ENTLConfig`` presets, the ``ENTL`` network.

Training-style use::

    from entl.model import ENTL, ENTLConfig
    model = ENTL(ENTLConfig.preset("entl-tiny"))
    out = model(ENTL.example_batch(model.config, B=2, T=6))
    out.loss, out.losses["frame"], out.logits["action"]        # (B, T, 7)

Streaming (one frame per step, temporal keys/values cached)::

    from entl.model import KVCache, tokens as tk
    origin = first_world_pose                                   # (x, y, θ°) of the episode start
    goal = tk.pointnav_goal(offset_xy)   # or tk.objectnav_goal(category)
    cache = KVCache()
    frame = {"image": img_tokens[None, None],                  # (1, 1, S)
             "pose": placeholder, "action": placeholder, "goal": goal[None, None],
             "prev_pose": last_pose_tokens, "prev_action": last_action,
             "prev_image": last_img_tokens[None, None]}     # omit the three at t = 0
    pose_logits = model.step(frame, cache, commit=False)["pose"]          # p_t (localization)
    frame["pose"] = predicted_or_sensed_pose_tokens
    action_logits = model.step(frame, cache, commit=False)["action"]      # a_t
    frame["action"] = chosen_action
    next_frame_logits = model.step(frame, cache)["frame"]   # I_{t+1} given a_t; frame now cached
    # a sliding window of W frames, as trained: pass max_context=model.config.window to each step
    # (or cache.trim(W - 1) after it: W - 1 cached frames and the new one)

World poses become tokens with ``tk.pose_tokens(poses, origin)`` and back with
``tk.tokens_to_pose`` / ``tk.to_world``.
"""

from entl.lazy import lazy_exports
from entl.model import tokens
from entl.model.config import PRESETS, ENTLConfig

# the model itself needs torch: imported when first used (``entl --help`` reads only the presets)
__getattr__ = lazy_exports(__name__, dict.fromkeys(("ENTL", "ENTLOutput", "KVCache", "Layout"), "model"))

__all__ = ["ENTL", "ENTLConfig", "ENTLOutput", "KVCache", "Layout", "PRESETS", "tokens"]
