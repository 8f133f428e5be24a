"""Training data: a torch ``Dataset`` over shard stores, with the SPEC §7 augmentations.

Samples stay uint8 where the store keeps them (BEV, masks) until :func:`to_model_input` turns a
batch into float on the device — 4× less host memory traffic and a faster hand-off to a GPU.

    ds = TrajectoryDataset(["shards/2011_09_30_drive_0034_sync.zarr"], augment=Augment(), seed=0)
    loader = DataLoader(ds, batch_size=64, sampler=BlockShuffleSampler(ds, seed=0), num_workers=2)
    for batch in loader:
        x = to_model_input(batch, device)        # (B, 4, 300, 400) float32: BEV / 255 ⊕ route mask
                                                 # [⊕ past mask] [⊕ history / 255]: input_channels(cfg)

Each item is a dict of numpy arrays (ego metres, x right, y forward):
    bev          uint8   (3, H, W)        intensity, height, density · 255
    route_mask   uint8   (H, W)           0/1, input channel 4
    past_mask    uint8   (H, W)           0/1, optional input channel 5 (``past_channel=True``)
    history      uint8   (3·N, H, W)      optional: the BEVs of the N previous keyframes in this keyframe's
                                          ego frame, nearest first (``history_frames=N``; toolkit/bev/history.py)
    traj_mask    uint8   (h, w)           0/1 road-segmentation target (h, w = H/4, W/4)
    heatmap      float32 (F, h, w)        one Gaussian per waypoint
    target_uv    float32 (F, 2)           normalised waypoint coordinates (SPEC §4)
    future       float32 (F, 2)           metric ground truth
    past         float32 (P, 2)           nearest first, NaN-padded
    route_offset float32 ()               lateral route shift applied (m)
    flipped      bool    ()               left-right flip applied
    index        int64   ()               global sample index
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from topotraj.models.config import AugmentConfig
from topotraj.toolkit.bev.history import history_sources, warp_history
from topotraj.toolkit.errors import ConfigError, StoreError
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.labels.meaning import check_same_meaning, sample_meaning
from topotraj.toolkit.labels.rasters import heatmaps, route_mask, trajectory_mask
from topotraj.toolkit.labels.route import shift_route_x
from topotraj.toolkit.labels.samples import LabelParams
from topotraj.toolkit.shards.layout import SAMPLES_PER_SHARD
from topotraj.toolkit.shards.store import ShardStore, find_stores

Augment = AugmentConfig
"""The SPEC §7 augmentations: the config's ``[augment]`` section itself (one definition of the numbers);
``cfg.augment`` is what training passes."""

NO_AUGMENT = Augment(flip_p=0.0, route_shift_m=0.0)


class _StoreHandle:
    """A store opened lazily per process: zarr handles must not cross a fork."""

    def __init__(self, path: Path):
        self.path = path
        self._pid: int | None = None
        self._store: ShardStore | None = None

    def get(self) -> ShardStore:
        if self._store is None or self._pid != os.getpid():
            self._store = ShardStore(self.path)
            self._pid = os.getpid()
        return self._store


class TrajectoryDataset(Dataset):
    """Every labelled sample (with a BEV) of the given stores, as model inputs and targets.

    Args:
        stores: store paths or folders of stores (``find_stores`` expands a folder).
        augment: augmentations; ``NO_AUGMENT`` for evaluation.
        seed: base seed; item ``i`` of epoch ``e`` draws from ``(seed, e, i)`` so runs repeat exactly,
            whatever the number of workers.
        cache_blocks: decoded 64-sample BEV blocks kept per process (pair with :class:`BlockShuffleSampler`).
        past_channel: also draw the past trajectory as ``past_mask`` (a fifth input channel).
        history_frames: also give the BEVs of the N previous keyframes, motion-compensated (``history``, 3·N
            planes); zero planes where a keyframe has fewer than N predecessors (:mod:`topotraj.toolkit.bev.history`).
    """

    def __init__(
        self,
        stores: Sequence[Path | str],
        augment: Augment = NO_AUGMENT,
        seed: int = 0,
        cache_blocks: int = 4,
        past_channel: bool = False,
        history_frames: int = 0,
    ):
        paths = [p for s in stores for p in find_stores(s)]
        if not paths:
            raise StoreError(f"no shard stores found in {', '.join(map(str, stores))}; run topotraj ingest first")
        self.handles = [_StoreHandle(p) for p in paths]
        self.augment = augment
        self.past_channel = past_channel
        self.history_frames = int(history_frames)
        self.seed = int(seed)
        self.epoch = 0
        self.cache_blocks = cache_blocks
        self._small_cache: dict[int, dict[str, np.ndarray]] = {}
        self._bev_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        counts, grids, params, meanings = [], [], [], []
        for h in self.handles:
            st = h.get()
            if not st.attrs.get("labelled") or not st.has_bev:
                raise StoreError(
                    f"{st.path} lacks {'labels' if not st.attrs.get('labelled') else 'a LiDAR BEV'}; "
                    "training needs stores ingested from a LiDAR recording with --map"
                )
            counts.append(len(st))
            grids.append(BevGrid.from_dict(st.attrs["grid"]))
            params.append(LabelParams.from_dict(st.attrs["label_params"]))
            meanings.append((str(st.path), sample_meaning(st.attrs["label_params"], st.attrs["grid"])))
        check_same_meaning(
            meanings,
            "the stores hold samples made differently",
            "train (and validate) on stores ingested and labelled with the same parameters and grid",
        )
        self.grid, self.params = grids[0], params[0]
        if augment.flip_p > 0 and self.grid.x_min_m != -self.grid.x_max_m:
            raise ConfigError(
                f"left-right flips need a grid symmetric in x, this one spans [{self.grid.x_min_m}, {self.grid.x_max_m}] m; "
                "set flip_p = 0 or use a symmetric grid"
            )
        self.offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def locate(self, index: int) -> tuple[int, int]:
        """(store number, row in that store) of a global sample index."""
        s = int(np.searchsorted(self.offsets, index, side="right") - 1)
        return s, int(index - self.offsets[s])

    def _small(self, s: int) -> dict[str, np.ndarray]:
        """The store's small per-sample arrays (geometry, keyframe map; with history the previous keyframes and
        their warps, ``history_kf`` (N, F) and ``history_warp`` (N, F, 2, 3)), read once per process."""
        if s not in self._small_cache:
            st = self.handles[s].get()
            small = {n: st.read(n) for n in ("sample_keyframe", "future", "past", "route", "route_past")}
            if self.history_frames:
                small["history_kf"], small["history_warp"] = history_sources(
                    st.read("keyframes/pose"),
                    small["sample_keyframe"],
                    self.history_frames,
                    self.grid,
                    self.params.keyframe_spacing_m,
                )
            self._small_cache[s] = small
        return self._small_cache[s]

    def _bev_block(self, s: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """(keyframes (M,) sorted, their BEV rows (M, 3, H, W)): those of the samples of block ``b`` (64 samples) of
        store ``s`` and, with history, of the keyframes before them; one contiguous read."""
        key = (s, b)
        if key not in self._bev_cache:
            st = self.handles[s].get()
            small = self._small(s)
            rows = slice(b * SAMPLES_PER_SHARD, (b + 1) * SAMPLES_PER_SHARD)
            kf = small["sample_keyframe"][rows]
            if self.history_frames:
                previous = small["history_kf"][rows]
                kf = np.concatenate([kf, previous[previous >= 0]])
            need = np.unique(kf)
            lo, hi = int(need[0]), int(need[-1]) + 1
            bev = st.array("bev")[lo:hi]
            if len(self._bev_cache) >= self.cache_blocks:
                self._bev_cache.pop(next(iter(self._bev_cache)))  # oldest first
            # samples are consecutive keyframes almost always: keep a view, copy only when they are not
            self._bev_cache[key] = (need, bev if len(need) == hi - lo else bev[need - lo])
        return self._bev_cache[key]

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in self.__getitems__([index]).items()}

    def __getitems__(self, indices: Sequence[int]) -> dict[str, np.ndarray]:
        """A whole batch, written straight into batch arrays (the DataLoader calls this with the
        batch's indices; no per-item dicts to stack). Targets are drawn from the stored geometry,
        which is cheaper than decoding the stored rasters and is needed anyway when augmenting."""
        g, p = self.grid, self.params
        n = len(indices)
        h, w = g.shape
        th, tw = g.scaled_shape(p.target_scale)
        f = p.num_future
        out: dict[str, np.ndarray] = {
            "bev": np.empty((n, 3, h, w), np.uint8),
            "route_mask": np.empty((n, h, w), np.uint8),
            "traj_mask": np.empty((n, th, tw), np.uint8),
            "heatmap": np.empty((n, f, th, tw), np.float32),
            "target_uv": np.empty((n, f, 2), np.float32),
            "future": np.empty((n, f, 2), np.float32),
            "past": np.empty((n, p.num_past, 2), np.float32),
            "route_offset": np.zeros(n, np.float32),
            "flipped": np.zeros(n, np.bool_),
            "index": np.asarray(indices, np.int64),
        }
        if self.past_channel:
            out["past_mask"] = np.empty((n, h, w), np.uint8)
        if self.history_frames:
            out["history"] = np.empty((n, 3 * self.history_frames, h, w), np.uint8)
        for j, index in enumerate(indices):
            s, row = self.locate(int(index))
            b, r = divmod(row, SAMPLES_PER_SHARD)
            small = self._small(s)
            rng = np.random.default_rng([self.seed, self.epoch, int(index)])
            flip = self.augment.flip_p > 0 and rng.random() < self.augment.flip_p
            offset = (
                float(rng.uniform(-self.augment.route_shift_m, self.augment.route_shift_m))
                if self.augment.route_shift_m > 0
                else 0.0
            )
            future, past = small["future"][row], small["past"][row]
            route, route_past = small["route"][row], small["route_past"][row]
            have, rows = self._bev_block(s, b)
            bev = rows[np.searchsorted(have, small["sample_keyframe"][row])]
            if self.history_frames:
                previous = small["history_kf"][row]
                # rows of absent keyframes are never read (warp_history zeroes their planes): any index serves
                prev_rows = rows[np.searchsorted(have, np.maximum(previous, have[0]))]
                warp_history(prev_rows, small["history_warp"][row], previous >= 0, out=out["history"][j])
            if flip:
                future, past, route, route_past = (_mirror(a) for a in (future, past, route, route_past))
                bev = bev[:, :, ::-1]
                if self.history_frames:  # the same mirror as the current BEV: the history is in its frame already
                    out["history"][j] = out["history"][j][:, :, ::-1].copy()
            if offset:
                route, route_past = shift_route_x(route, offset), shift_route_x(route_past, offset)
            out["bev"][j] = bev
            draw_inputs(out, j, route_past, route, past, g, p)
            trajectory_mask(past, future, g, p.road_width_m, p.target_scale, out=out["traj_mask"][j])
            heatmaps(future, g, p.target_scale, out=out["heatmap"][j])
            out["future"][j] = future
            out["past"][j] = past
            out["route_offset"][j] = offset
            out["flipped"][j] = flip
        out["target_uv"][:] = g.normalise(out["future"])
        return out


def draw_inputs(
    out: dict[str, np.ndarray],
    j: int,
    route_past: np.ndarray,
    route: np.ndarray,
    past: np.ndarray,
    grid: BevGrid,
    params: LabelParams,
) -> None:
    """Row ``j`` of the drawn input channels of a batch: ``route_mask`` from the (possibly shifted)
    route and, when ``out`` has one, ``past_mask`` from the past keyframes (oldest first, ending at
    the vehicle). The one input builder for training, evaluation and prediction."""
    route_mask(route_past, route, grid, params.road_width_m, out=out["route_mask"][j])
    if "past_mask" in out:
        route_mask(past, np.zeros((1, 2)), grid, params.road_width_m, out=out["past_mask"][j])


def input_batch(
    bev: np.ndarray,
    route_past: np.ndarray,
    route: np.ndarray,
    past: np.ndarray,
    grid: BevGrid,
    params: LabelParams,
    past_channel: bool = False,
    history: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Model inputs for N samples outside training (no augmentation): ``bev`` uint8 (N, 3, H, W) as
    stored, the route halves (N, R, 2) and past (N, P, 2) in ego metres, ``history`` uint8 (N, 3·F, H, W)
    from ``predictor.read_with_history`` for a model with history frames → the arrays :func:`to_model_input` takes."""
    n, (h, w) = len(bev), grid.shape
    out = {"bev": np.ascontiguousarray(bev), "route_mask": np.empty((n, h, w), np.uint8)}
    if past_channel:
        out["past_mask"] = np.empty((n, h, w), np.uint8)
    if history is not None:
        out["history"] = np.ascontiguousarray(history)
    for j in range(n):
        draw_inputs(out, j, route_past[j], route[j], past[j], grid, params)
    return out


def _mirror(xy: np.ndarray) -> np.ndarray:
    out = np.array(xy, dtype=np.float32, copy=True)
    out[..., 0] = -out[..., 0]
    return out


class BlockShuffleSampler(Sampler[int]):
    """Shuffles the order of 64-sample blocks, then the samples within each block, per epoch.

    Every sample comes once per epoch; consecutive indices share a block, so each shard file is read
    and decoded once per epoch instead of once per sample.

    Distributed (``world > 1``): every rank draws the same epoch order and takes its own contiguous
    slice of it (blocks stay together), padded by wrapping so all ranks run the same number of steps.
    ``skip``: leave out the first samples of this rank's order (resuming mid-epoch).
    """

    def __init__(self, dataset: TrajectoryDataset, seed: int = 0, rank: int = 0, world: int = 1):
        self.dataset = dataset
        self.seed = seed
        self.epoch = 0
        self.rank, self.world = rank, world
        self.skip = 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.epoch = epoch
        self.skip = skip
        self.dataset.set_epoch(epoch)

    @property
    def per_rank(self) -> int:
        return -(-len(self.dataset) // self.world)

    def __len__(self) -> int:
        return self.per_rank - self.skip

    def epoch_order(self) -> np.ndarray:
        """All sample indices of this epoch in the order every rank agrees on."""
        rng = np.random.default_rng([self.seed, self.epoch])
        blocks = []
        for s in range(len(self.dataset.handles)):
            a, e = int(self.dataset.offsets[s]), int(self.dataset.offsets[s + 1])
            for b in range(a, e, SAMPLES_PER_SHARD):
                blocks.append(np.arange(b, min(b + SAMPLES_PER_SHARD, e)))
        return (
            np.concatenate([rng.permutation(blocks[k]) for k in rng.permutation(len(blocks))])
            if blocks
            else np.zeros(0, np.int64)
        )

    def __iter__(self) -> Iterator[int]:
        order = self.epoch_order()
        if self.world > 1:
            total = self.per_rank * self.world
            order = np.resize(order, total)  # wraps around: the last ranks repeat a few samples
            order = order[self.rank * self.per_rank : (self.rank + 1) * self.per_rank]
        yield from (int(i) for i in order[self.skip :])


def collate(batch: dict[str, np.ndarray] | list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    """Batch arrays → tensors without copying (uint8 stays uint8). Accepts the dict that
    ``__getitems__`` returns or, for other callers, a list of single items."""
    if isinstance(batch, list):
        batch = {k: np.stack([it[k] for it in batch]) for k in batch[0]}
    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in batch.items()}


def to_model_input(batch: dict[str, torch.Tensor], device: torch.device | str = "cpu") -> torch.Tensor:
    """(B, 4, H, W) float32 on ``device``: BEV / 255 ⊕ route mask (⊕ past mask when the batch has one:
    (B, 5, H, W); ⊕ history / 255 when it has one: 3·F planes more, ``backbone.input_channels``); the
    conversion happens on the device."""
    bev = batch["bev"].to(device, non_blocking=True)
    planes = [bev.float().div_(255.0), batch["route_mask"].to(device, non_blocking=True).unsqueeze(1).float()]
    if "past_mask" in batch:
        planes.append(batch["past_mask"].to(device, non_blocking=True).unsqueeze(1).float())
    if "history" in batch:
        planes.append(batch["history"].to(device, non_blocking=True).float().div_(255.0))
    return torch.cat(planes, dim=1)
