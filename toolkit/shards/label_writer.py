"""The label arrays of a store written from per-sample geometry: the store-writing half of labelling
(``toolkit.labels.labelling.label_track`` computes the geometry; labels never import the store)."""

from __future__ import annotations

import zarr

from ..grid import BevGrid
from ..labels.arrays import RASTER_ARRAYS, draw_targets, sample_arrays
from ..labels.samples import LabelParams, SampleLabels
from ..progress import Progress
from .layout import SAMPLES_PER_SHARD, ArraySpec
from .store import create_array, write_arrays


def write_labels(
    group: zarr.Group,
    specs: dict[str, ArraySpec],
    labels: SampleLabels,
    grid: BevGrid,
    params: LabelParams,
    progress: Progress | None = None,
) -> None:
    """Write every per-sample array of ``labels`` into ``group``: the geometry whole, the rasters drawn
    and written one shard (:data:`SAMPLES_PER_SHARD` rows) at a time, so memory does not grow with
    the drive. The stored bytes are those of writing each whole array at once (every write covers
    whole shards). ``progress("labels", done, total)`` after each shard."""
    write_arrays(group, specs, sample_arrays(labels))
    n = len(labels)
    rasters = {name: create_array(group, specs[name], n) for name in RASTER_ARRAYS}
    for a in range(0, n, SAMPLES_PER_SHARD):
        rows = range(a, min(a + SAMPLES_PER_SHARD, n))
        for name, block in draw_targets(labels, grid, params, rows).items():
            rasters[name][rows.start : rows.stop] = block
        if progress is not None:
            progress("labels", rows.stop, n)
