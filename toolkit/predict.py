"""Predict at every keyframe of a store, where there is no ground truth yet.

    store (keyframe poses, BEV) + map ──labels.keyframe_context──▶ EvalBatch chunks ──predictor──▶ sinks

Works chunk by chunk: memory is bounded by the chunk size, whatever the recording's length. The
inputs are built by the same function labelling uses (:func:`keyframe_context`), so a keyframe that
is also a sample gets exactly the inputs evaluation gives it; a learned predictor reads the BEV rows (and, with
``model.history_frames``, those of the previous keyframes and their poses) from the batch's store itself. Sinks write a zarr store, a CSV or a
JSON file as the chunks arrive.
"""

from __future__ import annotations

import csv
import math
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Callable, Iterator, Protocol, cast

import numpy as np
import zarr

from .errors import StoreError
from .eval.evaluate import EvalBatch, Predictor
from .eval.prediction import Prediction
from .files import discard, dumps_json, json_safe, make_parents, remove_made, writing
from .labels.labelling import check_map_near, map_in_crs
from .labels.route import track_along_route
from .labels.samples import LabelParams, keyframe_context
from .maps.io import map_attrs
from .maps.topomap import TopoMap
from .shards.store import ShardStore, settle_pending_io
from .version import TOOL_VERSION

PREDICTIONS_KIND = "topotraj-predictions"
FORMATS = (".zarr", ".csv", ".json")


def predictable_keyframes(store: ShardStore) -> np.ndarray:
    """Ranks (K',) of the keyframes predict serves: every keyframe, except on a store with a LiDAR BEV
    those without a scan (``keyframes/scan_index`` −1: an all-zero BEV row that is no input)."""
    if store.has_bev:
        return np.flatnonzero(store.read("keyframes/scan_index") >= 0)
    return np.arange(int(store.array("keyframes/t_ns").shape[0]))


def keyframe_batches(store: ShardStore, topomap: TopoMap, chunk: int = 256) -> Iterator[EvalBatch]:
    """Every keyframe of :func:`predictable_keyframes` in order, ``chunk`` at a time, with its past and
    local route against ``topomap`` (``future`` is None: nothing here looks ahead)."""
    poses = store.read("keyframes/pose")
    if len(poses) == 0:
        raise StoreError(f"{store.path} has no keyframes; nothing to predict")
    served = predictable_keyframes(store)
    if len(served) == 0:
        raise StoreError(f"{store.path}: none of its {len(poses)} keyframes has a LiDAR scan; nothing to predict")
    params = LabelParams.from_dict(store.attrs["label_params"])
    route_xy = map_in_crs(topomap, store.attrs["crs"])
    check_map_near(poses[:, :2], route_xy, str(store.path), topomap.meta.get("path", "the map"))
    match = track_along_route(poses[:, :2], route_xy, params.route).index
    for a in range(0, len(served), chunk):
        ranks = served[a : a + chunk]
        past, route, route_past = keyframe_context(poses, match, route_xy, ranks, params)
        yield EvalBatch(past=past, route=route, route_past=route_past, store=store, keyframe=ranks)


class Sink(Protocol):
    path: Path

    def write(self, batch: EvalBatch, pred: Prediction) -> None: ...
    def close(self) -> None: ...
    def abort(self) -> None: ...


def header(store: ShardStore, topomap: TopoMap, model: str, model_run: dict | None) -> dict:
    """What every prediction file says about itself."""
    return {
        "kind": PREDICTIONS_KIND,
        "tool_version": TOOL_VERSION,
        "model": model,
        "model_run": model_run,
        "store": str(store.path),
        "source": store.attrs.get("source", {}),
        "map": map_attrs(topomap),
        "crs": store.attrs.get("crs"),
        "keyframes": int(store.array("keyframes/t_ns").shape[0]),
        "keyframes_without_scan": int(store.array("keyframes/t_ns").shape[0]) - len(predictable_keyframes(store)),
        "frame": "ego metres of each keyframe: x right, y forward; pose is UTM x, y (m), yaw (rad, 0 = east, CCW)",
    }


def _rows(batch: EvalBatch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    store, kf = batch.store, batch.keyframe
    assert store is not None and kf is not None
    lo, hi = int(kf.min()), int(kf.max()) + 1
    return kf, store.array("keyframes/t_ns")[lo:hi][kf - lo], store.array("keyframes/pose")[lo:hi][kf - lo]


class ZarrSink:
    """A zarr v3 group: ``keyframe`` (K,), ``t_ns`` (K,), ``pose`` (K, 3), ``modes`` (K, M, T, 2)
    float32 ego metres, ``probs`` (K, M) float32; attributes from :func:`header`. Row k is keyframe k;
    the row of a keyframe without a scan (not predicted) holds ``keyframe`` −1, ``t_ns`` −1 and NaN."""

    FILL = {"keyframe": -1, "t_ns": -1, "pose": np.nan, "modes": np.nan, "probs": np.nan}

    def __init__(self, path: Path, meta: dict):
        self.path, self.meta, self.count = path, meta, int(meta["keyframes"])
        self.tmp = path.with_name(path.name + ".partial")
        self.made: list[Path] = []
        with _guard(self):
            self.made = make_parents(path)
            self.group = zarr.open_group(str(self.tmp), mode="w", zarr_format=3)
            self.group.attrs.update(json_safe({**meta, "complete": False}))

    def write(self, batch: EvalBatch, pred: Prediction) -> None:
        with _guard(self):
            self._write(batch, pred)

    def _write(self, batch: EvalBatch, pred: Prediction) -> None:
        kf, t_ns, pose = _rows(batch)
        if "modes" not in self.group:
            _, m, t, _ = pred.modes.shape
            for name, dtype, tail in (
                ("keyframe", "int64", ()),
                ("t_ns", "int64", ()),
                ("pose", "float64", (3,)),
                ("modes", "float32", (m, t, 2)),
                ("probs", "float32", (m,)),
            ):
                self.group.create_array(
                    name,
                    shape=(self.count, *tail),
                    dtype=dtype,
                    chunks=(min(1024, self.count), *tail),
                    fill_value=self.FILL[name],
                )
        a, b = int(kf[0]), int(kf[-1]) + 1
        for name, value in (("keyframe", kf), ("t_ns", t_ns), ("pose", pose), ("modes", pred.modes), ("probs", pred.probs)):
            arr = cast("zarr.Array", self.group[name])
            block = np.full((b - a, *arr.shape[1:]), self.FILL[name], dtype=arr.dtype)
            block[kf - a] = value  # keyframes between a and b that were not predicted keep the fill
            arr[a:b] = block

    def close(self) -> None:
        with _guard(self):
            self.group.attrs["complete"] = True
            if self.path.exists():
                shutil.rmtree(self.path)
            self.tmp.rename(self.path)

    def abort(self) -> None:
        settle_pending_io()  # chunk writes still in flight would recreate files under the removed folder
        discard(self.tmp)
        remove_made(self.made)


def _cell(v: float, digits: int) -> str:
    """A CSV number; empty where there is none (a mode a baseline cannot give, e.g. const-vel without a past):
    the missing value of CSV readers (pandas, R, spreadsheets), as ``null`` is JSON's."""
    return f"{v:.{digits}f}" if math.isfinite(v) else ""


class CsvSink:
    """One line per keyframe and mode: keyframe, t_ns, UTM pose, mode, probability, x0, y0, … (ego m)."""

    def __init__(self, path: Path, meta: dict):
        self.path, self.tmp = path, path.with_name(f".{path.name}.partial")
        self.file: IO[str] | None = None
        self.made: list[Path] = []
        with _guard(self):
            self.made = make_parents(path)
            self.file = open(self.tmp, "w", newline="")
        self.out = csv.writer(self.file)
        self.wrote_header = False

    def write(self, batch: EvalBatch, pred: Prediction) -> None:
        with _guard(self):
            self._write(batch, pred)

    def _write(self, batch: EvalBatch, pred: Prediction) -> None:
        kf, t_ns, pose = _rows(batch)
        t = pred.modes.shape[2]
        if not self.wrote_header:
            self.out.writerow(
                ["keyframe", "t_ns", "utm_x", "utm_y", "yaw_rad", "mode", "prob", *[f"{c}{i}" for i in range(t) for c in "xy"]]
            )
            self.wrote_header = True
        for i in range(len(kf)):
            for k in np.argsort(-pred.probs[i], kind="stable"):
                self.out.writerow(
                    [
                        int(kf[i]),
                        int(t_ns[i]),
                        _cell(pose[i, 0], 3),
                        _cell(pose[i, 1], 3),
                        _cell(pose[i, 2], 6),
                        int(k),
                        _cell(pred.probs[i, k], 6),
                        *(_cell(v, 3) for v in pred.modes[i, k].ravel()),
                    ]
                )

    def close(self) -> None:
        with _guard(self):
            assert self.file is not None
            self.file.close()
            self.tmp.replace(self.path)

    def abort(self) -> None:
        _close_quietly(self.file)
        discard(self.tmp)
        remove_made(self.made)


class JsonSink:
    """``{header…, "predictions": [{keyframe, t_ns, pose, modes, probs}, …]}``, written as it goes."""

    def __init__(self, path: Path, meta: dict):
        self.path, self.tmp = path, path.with_name(f".{path.name}.partial")
        self.file: IO[str] | None = None
        self.made: list[Path] = []
        with _guard(self):
            self.made = make_parents(path)
            self.file = open(self.tmp, "w")
            head = dumps_json(meta, indent=1)
            self.file.write(head[:-1].rstrip() + ',\n "predictions": [\n')
        self.first = True

    def write(self, batch: EvalBatch, pred: Prediction) -> None:
        kf, t_ns, pose = _rows(batch)
        with _guard(self):
            assert self.file is not None
            for i in range(len(kf)):
                item = {
                    "keyframe": int(kf[i]),
                    "t_ns": int(t_ns[i]),
                    "pose": [round(float(v), 6) for v in pose[i]],
                    "modes": np.round(pred.modes[i], 3).tolist(),
                    "probs": np.round(pred.probs[i], 6).tolist(),
                }
                # strict JSON: a mode a predictor could not give (const-vel without a past) is null, not NaN
                self.file.write(("" if self.first else ",\n") + "  " + dumps_json(item))
                self.first = False

    def close(self) -> None:
        with _guard(self):
            assert self.file is not None
            self.file.write("\n ]\n}\n")
            self.file.close()
            self.tmp.replace(self.path)

    def abort(self) -> None:
        _close_quietly(self.file)
        discard(self.tmp)
        remove_made(self.made)


@contextmanager
def _guard(sink: Sink) -> Iterator[None]:
    """A sink's file work: an ``OSError`` (full disk, read-only folder) becomes one :class:`OutputError`
    naming the predictions file, and any failure drops the unfinished file (:meth:`Sink.abort`)."""
    try:
        with writing(sink.path, "-o"):
            yield
    except BaseException:
        sink.abort()
        raise


def _close_quietly(file: IO[str] | None) -> None:
    """Close a file whose write already failed: flushing its buffer fails the same way again."""
    if file is None:
        return
    try:
        file.close()
    except OSError:
        pass


def open_sink(path: Path, meta: dict) -> Sink:
    """The sink for ``path``'s suffix (.zarr, .csv or .json)."""
    sinks: dict[str, Callable[[Path, dict], Sink]] = {".zarr": ZarrSink, ".csv": CsvSink, ".json": JsonSink}
    if path.suffix not in sinks:
        raise StoreError(f"-o {path}: predictions are written as {', '.join(FORMATS)}; pick one of these suffixes")
    return sinks[path.suffix](path, meta)


def predict_store(
    store: ShardStore,
    topomap: TopoMap,
    predictor: Predictor,
    sinks: list[Sink],
    chunk: int = 256,
    on_chunk: Callable[[EvalBatch, Prediction], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Predict every keyframe of ``store`` that has its inputs (:func:`predictable_keyframes`: not
    those without a LiDAR scan) and hand each chunk to ``sinks`` (and ``on_chunk``). Returns the
    number of keyframes predicted. Sinks are closed when all went well, and dropped (no partial file
    left) when anything failed or was interrupted."""
    total = len(predictable_keyframes(store))
    done = 0
    try:
        for batch in keyframe_batches(store, topomap, chunk):
            pred = predictor(batch)
            for sink in sinks:
                sink.write(batch, pred)
            if on_chunk is not None:
                on_chunk(batch, pred)
            done += len(batch)
            if progress is not None:
                progress(done, total)
        for sink in sinks:
            sink.close()
    except BaseException:
        for sink in sinks:
            sink.abort()
        raise
    return done
