"""The streaming ENTL agent: one frame per step, a temporal key/value cache, its own pose."""

from entl.agent.agent import Agent, StreamingPolicy

__all__ = ["Agent", "StreamingPolicy"]
