"""Trained models as predictors: ``load_model(run_dir)`` and a ``LearnedPredictor`` that eval and
predict call like the non-learned ones (EvalBatch → Prediction).

Inputs are drawn by :func:`topotraj.models.data.input_batch` — the same builder training uses — so a
perturbed route in evaluation is redrawn exactly as the training loader draws it.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence, cast

import numpy as np
import torch
from torch import nn

from topotraj.models.config import Config, apply_overrides, config_from_dict
from topotraj.models.data import input_batch, to_model_input
from topotraj.models.nonlearned import NONLEARNED, predict
from topotraj.models.shipped import is_pretrained, pretrained_checkpoint
from topotraj.models.training.checkpoint import load_checkpoint, resolve_checkpoint
from topotraj.models.zoo import ZooModel, build_model
from topotraj.models.zoo.generative import GENERATIVE, SAMPLING_KEYS
from topotraj.models.zoo.registry import check_predictor
from topotraj.toolkit.bev.history import history_sources, warp_history
from topotraj.toolkit.errors import ConfigError, StoreError, reason
from topotraj.toolkit.eval.evaluate import EvalBatch, check_finite
from topotraj.toolkit.eval.prediction import Prediction
from topotraj.toolkit.files import sha256_file
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.labels.meaning import check_same_meaning, sample_meaning
from topotraj.toolkit.labels.samples import LabelParams
from topotraj.toolkit.shards.store import ShardStore


@dataclass
class LoadedModel:
    """A model rebuilt from its checkpoint, in eval mode, with what it was trained on."""

    model: nn.Module
    cfg: Config
    grid: BevGrid
    params: LabelParams
    checkpoint: Path
    epoch: int

    @property
    def name(self) -> str:
        return self.cfg.model.name


def load_model(path: Path | str, device: str | torch.device = "cpu", overrides: Sequence[str] = ()) -> LoadedModel:
    """A run folder (its best checkpoint), a checkpoint file or a shipped model (``pretrained:NAME``,
    :mod:`topotraj.models.shipped`) → the model on ``device``; every checkpoint is checked the same way.

    ``overrides``: ``model.key=value`` changes of how a generative model samples (``SAMPLING_KEYS``), applied
    to generative models only; any other key would not fit the trained weights and is refused.
    """
    ckpt_path = pretrained_checkpoint(str(path)) if is_pretrained(str(path)) else resolve_checkpoint(Path(path))
    state = load_checkpoint(ckpt_path)  # format, keys, checksums, finite weights
    if not isinstance(state["config"], dict):
        raise StoreError(f"{ckpt_path} holds no config table; use a checkpoint written by topotraj train")
    doc = state["config"]
    check_sampling_overrides(overrides)
    if overrides and doc.get("model", {}).get("name") in GENERATIVE:
        doc = apply_overrides(doc, overrides)
    cfg = config_from_dict(doc, f"the config stored in {ckpt_path}" + (f" with --set {' '.join(overrides)}" if overrides else ""))
    try:
        grid, params = BevGrid.from_dict(state["grid"]), LabelParams.from_dict(state["label_params"])
        buffers = {k: v.numpy() for k, v in state.get("buffers", {}).items()}
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise StoreError(
            f"{ckpt_path}: its grid, label parameters or buffers are unreadable ({reason(e, 120)}); retrain"
        ) from None
    model, _ = build_model(cfg, grid, params, buffers)
    try:
        model.load_state_dict(state["model"])
    except (RuntimeError, TypeError, AttributeError) as e:
        raise StoreError(f"{ckpt_path}: the weights do not fit model {cfg.model.name} as configured ({reason(e, 160)})") from None
    model.to(device).eval()
    return LoadedModel(model, cfg, grid, params, ckpt_path, int(state.get("epoch", 0)))


def check_sampling_overrides(overrides: Sequence[str]) -> None:
    """Only a generative model's sampling settings may change after training; one line otherwise."""
    allowed = [f"model.{k}" for k in SAMPLING_KEYS]
    for item in overrides:
        if item.partition("=")[0].strip() not in allowed:
            raise ConfigError(
                f"--set {item!r}: a trained model's config is fixed; only the sampling of "
                f"{' and '.join(GENERATIVE)} may change after training: {', '.join(allowed)}"
            )


def sample_seeds(seed: int, store_name: str, keyframes: np.ndarray) -> torch.Tensor:
    """A sampling seed per row (N,) int64 from ``--seed``, the store and the keyframe: a sample's draw does not
    depend on the batch it is predicted in."""
    base = (int(seed) * 1_000_003 + zlib.crc32(store_name.encode())) % (1 << 40)
    return torch.as_tensor(base * 1_000_033 + np.asarray(keyframes, np.int64), dtype=torch.int64)


class LearnedPredictor:
    """EvalBatch → Prediction for a torch model; batched, no gradients, BEV read from the batch's store.

    Args:
        model: a zoo model (``forward`` + ``modes``) on ``device``.
        grid, params: what the model was trained on; stores that disagree are refused.
        past_channel: draw the past mask as a fifth channel.
        history_frames: give the model the BEVs of this many previous keyframes (:func:`read_with_history`).
        progress: ``progress(done, total)`` after each chunk.
        seed: seeds the generative models' sampling (with the store and keyframe of each row).
    """

    def __init__(
        self,
        model: nn.Module,
        grid: BevGrid,
        params: LabelParams,
        device: str | torch.device = "cpu",
        batch_size: int = 64,
        past_channel: bool = False,
        amp_dtype: torch.dtype | None = None,
        progress: Callable[[int, int], None] | None = None,
        channels_last: bool = False,
        seed: int = 0,
        history_frames: int = 0,
    ):
        self.model, self.grid, self.params, self.seed = model, grid, params, seed
        self.history_frames = history_frames
        self._poses: dict[str, np.ndarray] = {}  # keyframes/pose of each store read, for the history planes
        self.device = torch.device(device)
        self.channels_last = channels_last
        if channels_last:
            self.model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # torch's overloads omit this documented form
        self.batch_size, self.past_channel, self.amp_dtype, self.progress = batch_size, past_channel, amp_dtype, progress
        self.source = "in memory"
        """What the model is, for messages (the checkpoint it was loaded from)."""

    @classmethod
    def from_loaded(
        cls,
        loaded: LoadedModel,
        device: str | torch.device = "cpu",
        batch_size: int = 64,
        progress: Callable[[int, int], None] | None = None,
        seed: int = 0,
    ) -> LearnedPredictor:
        mode = loaded.cfg.train.channels_last
        channels_last = mode == "on" or (mode == "auto" and torch.device(device).type == "cuda")
        predictor = cls(
            loaded.model,
            loaded.grid,
            loaded.params,
            device,
            batch_size,
            loaded.cfg.model.past_channel,
            progress=progress,
            channels_last=channels_last,
            seed=seed,
            history_frames=loaded.cfg.model.history_frames,
        )
        predictor.source = str(loaded.checkpoint)
        return predictor

    def check_store(self, store: ShardStore) -> None:
        """Refuse a store whose samples mean something else than the model's training samples (keyframe
        spacing, waypoints, grid, … :mod:`topotraj.toolkit.labels.meaning`), or that has no BEV."""
        check_same_meaning(
            [
                ("model", sample_meaning(self.params.to_dict(), self.grid.to_dict())),
                ("store", sample_meaning(store.attrs["label_params"], store.attrs["grid"])),
            ],
            f"{store.path} holds samples made differently from the model's training samples",
            "ingest the recording with the model's parameters and grid (topotraj predict on the recording does), "
            "or use a model trained on stores like this one",
        )
        if not store.has_bev:
            raise StoreError(f"{store.path} has no LiDAR BEV; learned models need stores ingested from a LiDAR recording")

    @torch.no_grad()
    def _forward(self, inputs: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        x = to_model_input({k: torch.from_numpy(v) for k, v in inputs.items()}, self.device)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.autocast(self.device.type, dtype=self.amp_dtype or torch.bfloat16, enabled=self.amp_dtype is not None):
            return self.model(x)

    @torch.no_grad()
    def predict_inputs(self, inputs: dict[str, np.ndarray], seeds: torch.Tensor | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Modes (N, K, T, 2) metres and probabilities (N, K) for arrays from :func:`input_batch`; ``seeds`` (N,)
        seed the sampling of generative models (:func:`sample_seeds`; others ignore them)."""
        out = self._forward(inputs)
        if seeds is not None:
            out["sample_seeds"] = seeds
        modes, probs = cast(ZooModel, self.model).modes(out)
        return modes.float().cpu().numpy(), probs.float().cpu().numpy()

    @torch.no_grad()
    def outputs(self, batch: EvalBatch, rows: slice | np.ndarray) -> dict[str, torch.Tensor]:
        """The model's raw outputs (its forward dict: ``heatmap``, ``road_logits``, …) for ``rows`` of ``batch``."""
        return self._forward(self._inputs(batch, rows))

    def _inputs(self, batch: EvalBatch, rows: slice | np.ndarray) -> dict[str, np.ndarray]:
        if batch.store is None or batch.keyframe is None:
            raise ValueError("a learned predictor reads the BEV: the EvalBatch needs its store and keyframe rows")
        keyframes = batch.keyframe[rows]
        if self.history_frames:
            key = str(batch.store.path)
            if key not in self._poses:
                self._poses = {key: batch.store.read("keyframes/pose")}  # the last store only: eval goes store by store
            poses = self._poses[key]
            bev, history = read_with_history(batch.store, keyframes, self.history_frames, self.grid, self.params, poses)
        else:
            bev, history = read_bev_rows(batch.store, keyframes), None
        return input_batch(
            bev, batch.route_past[rows], batch.route[rows], batch.past[rows], self.grid, self.params, self.past_channel, history
        )

    def __call__(self, batch: EvalBatch) -> Prediction:
        if batch.store is None:
            raise ValueError("a learned predictor reads the BEV: the EvalBatch needs its store and keyframe rows")
        self.check_store(batch.store)
        modes, probs = [], []
        n = len(batch)
        for a in range(0, n, self.batch_size):
            rows = slice(a, min(a + self.batch_size, n))
            assert batch.keyframe is not None  # _inputs refuses a batch without them
            seeds = sample_seeds(self.seed, batch.store.name, batch.keyframe[rows])
            m, p = self.predict_inputs(self._inputs(batch, rows), seeds)
            modes.append(m)
            probs.append(p)
            if self.progress:
                self.progress(rows.stop, n)
        return check_finite(
            Prediction(np.concatenate(modes), np.concatenate(probs)),
            batch,
            f"the model {self.source}",
            "its weights have diverged or are damaged; retrain it, or pass an earlier checkpoint",
        )

    @torch.no_grad()
    def overlays(self, batch: EvalBatch) -> dict[str, np.ndarray]:
        """What the model sees of the road, for pictures: ``heatmap`` (N, h, w), the waypoint heatmaps'
        maximum clipped to [0, 1], and ``road`` (N, h, w), the road-mask probability — at the
        model's target scale, for the models that predict them (empty dict otherwise)."""
        found: dict[str, list[np.ndarray]] = {}
        for a in range(0, len(batch), self.batch_size):
            out = self._forward(self._inputs(batch, slice(a, min(a + self.batch_size, len(batch)))))
            if out.get("heatmap") is not None:
                found.setdefault("heatmap", []).append(out["heatmap"].float().amax(dim=1).clamp(0, 1).cpu().numpy())
            if out.get("road_logits") is not None:
                found.setdefault("road", []).append(torch.sigmoid(out["road_logits"].float())[:, 0].cpu().numpy())
        return {k: np.concatenate(v) for k, v in found.items()}


def read_bev_rows(store: ShardStore, keyframes: np.ndarray) -> np.ndarray:
    """BEV (N, 3, H, W) uint8 of ``keyframes``: one contiguous read when they are (nearly) consecutive,
    as evaluation and prediction batches are; row by row when they are scattered (picture selections)."""
    arr = store.array("bev")
    k = np.asarray(keyframes, np.int64)
    lo, hi = int(k.min()), int(k.max()) + 1
    if hi - lo <= 2 * len(k) + 8:
        return arr[lo:hi][k - lo]
    return np.stack([arr[int(i)] for i in k])


def read_with_history(
    store: ShardStore,
    keyframes: np.ndarray,
    frames: int,
    grid: BevGrid,
    params: LabelParams,
    poses: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """BEV (N, 3, H, W) and history planes (N, 3·F, H, W), uint8, of ``keyframes`` (N,) of ``store`` outside
    training: the BEVs of the F previous keyframes warped into each keyframe's frame, as the training loader makes
    them (:mod:`topotraj.toolkit.bev.history`). The rows of the keyframes and of their predecessors are read once
    (consecutive keyframes share most of them). ``poses``: the store's ``keyframes/pose`` when the caller has it."""
    keyframes = np.asarray(keyframes, np.int64)
    poses = store.read("keyframes/pose") if poses is None else poses
    previous, warps = history_sources(poses, keyframes, frames, grid, params.keyframe_spacing_m)
    present = previous >= 0
    need = np.unique(np.concatenate([keyframes, previous[present]]))
    rows = read_bev_rows(store, need)
    h, w = grid.shape
    history = np.empty((len(keyframes), 3 * frames, h, w), np.uint8)
    for i in range(len(keyframes)):
        prev_rows = rows[np.searchsorted(need, np.maximum(previous[i], need[0]))]  # absent ones are not read
        warp_history(prev_rows, warps[i], present[i], out=history[i])
    return rows[np.searchsorted(need, keyframes)], history


@dataclass
class NamedPredictor:
    """A predictor as the commands use it: what to call, what to call it, what the report says of it.

    Attributes:
        name: the model's name ("const-vel", "route", "topotraj", "mtp", …).
        label: the name shown in tables and pictures; names the run folder for trained models.
        predict: EvalBatch → Prediction.
        run: for trained models, the report's ``model_run`` entry (checkpoint, config, data hashes).
        learned: the :class:`LearnedPredictor` behind ``predict``, for overlays and progress.
    """

    name: str
    label: str
    predict: Callable[[EvalBatch], Prediction]
    run: dict | None = None
    learned: LearnedPredictor | None = None


def open_predictor(
    spec: str, device: str = "cpu", batch_size: int = 64, overrides: Sequence[str] = (), seed: int = 0
) -> NamedPredictor:
    """``spec`` is a non-learned predictor's name or a run folder / checkpoint of ``topotraj train``;
    ``overrides`` and ``seed``: a generative model's sampling settings (:func:`load_model`) and seed."""
    check_predictor(spec)
    if spec in NONLEARNED:
        return NamedPredictor(spec, spec, lambda b: predict(spec, b.past, b.route_past, b.route))
    loaded = load_model(spec, device, overrides)
    learned = LearnedPredictor.from_loaded(loaded, device, batch_size, seed=seed)
    return NamedPredictor(loaded.name, model_label(spec, loaded), learned, run_info(loaded, device), learned)


def run_folder_of(checkpoint: Path) -> Path:
    """The run folder a checkpoint belongs to: ``RUN/checkpoints/x.pt`` → RUN; a shipped model's folder otherwise."""
    return checkpoint.parent.parent if checkpoint.parent.name == "checkpoints" else checkpoint.parent


def model_label(spec: str, loaded: LoadedModel) -> str:
    """What tables and pictures call a trained model: its name and its run's name (not the run's whole path),
    with the checkpoint when one was named: ``topotraj (lite-e40)``, ``topotraj (lite-e40, last.pt)``,
    ``topotraj (pretrained:kitti-sim-lite)``."""
    if is_pretrained(spec):
        return f"{loaded.name} ({spec})"
    run = run_folder_of(loaded.checkpoint).name
    return f"{loaded.name} ({run})" if Path(spec).is_dir() else f"{loaded.name} ({run}, {loaded.checkpoint.name})"


def run_info(loaded: LoadedModel, device: str) -> dict:
    """The report's ``model_run`` entry: which run, checkpoint and config, with their SHA-256, and the
    stores it was trained on."""
    run_dir = run_folder_of(loaded.checkpoint)
    run_json = run_dir / "run.json"
    meta = json.loads(run_json.read_text()) if run_json.exists() else {}
    config = loaded.cfg.to_dict()
    return {
        "run_dir": str(run_dir),
        "checkpoint": str(loaded.checkpoint),
        "checkpoint_sha256": sha256_file(loaded.checkpoint),
        "epoch": loaded.epoch,
        "model": loaded.name,
        "profile": loaded.cfg.profile,
        "config": config,
        "config_sha256": hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest(),
        "train_stores": meta.get("stores", []),
        "device": device,
    }
