"""The streaming ENTL agent: one frame per step, a temporal key/value cache, its own pose."""

from entl.lazy import lazy_exports

__getattr__ = lazy_exports(__name__, dict.fromkeys(("Agent", "StreamingPolicy"), "agent"))  # torch

__all__ = ["Agent", "StreamingPolicy"]
