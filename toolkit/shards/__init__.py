"""Shard stores: the zarr v3 layout, writing and reading."""
