"""ENTL model (DESIGN §4–5): pose/action/goal tokens, ``ENTLConfig`` presets, the ``ENTL`` network.

    from entl.model import ENTL, ENTLConfig
    model = ENTL(ENTLConfig.preset("entl-tiny"))
    out = model(ENTL.example_batch(model.config, B=2, T=6))
    out.loss, out.losses["frame"], out.logits["action"]        # (B, T, 7)
"""

from entl.model.config import PRESETS, ENTLConfig
from entl.model.model import ENTL, ENTLOutput, KVCache, Layout

__all__ = ["ENTL", "ENTLConfig", "ENTLOutput", "KVCache", "Layout", "PRESETS"]
