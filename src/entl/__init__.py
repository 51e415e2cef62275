"""ENTL: Embodied Navigation Trajectory Learner.

Stages, one subpackage each, handing off through files on disk:
``envs`` (MiniWorld houses) -> ``expert`` (tours) -> ``data`` (zarr shards) ->
``tokenizer`` (VQ image tokens) -> ``model`` / ``train`` (ENTL) -> ``agent`` (streaming) ->
``eval`` (metrics) -> ``report``.
"""

__version__ = "0.1.0"
