"""Trajectory datasets: zarr v3 shards of expert episodes, a manifest, collection and checks.

Layout of a dataset directory::

    DIR/collection.json        settings the collection was made with (split, resolution, ...)
    DIR/manifest.json          shards in order, with frame/episode counts and checksums
    DIR/shard-00000.zarr       one zarr v3 group per shard (see ``entl.data.store``)
    DIR/tokens-<hash>/         tokenized views, one per tokenizer (see ``entl.tokenizer``)
"""

from entl.lazy import lazy_exports

__getattr__ = lazy_exports(__name__, dict.fromkeys(("Dataset", "EpisodeBuffer", "publish_shard", "read_shard"),
                                                  "store"))  # zarr

__all__ = ["Dataset", "EpisodeBuffer", "publish_shard", "read_shard"]
