"""Predictions on a store → Foxglove MCAP frames: one frame per sample (eval) or keyframe (predict),
on the recording's own timestamps, with its BEV, route, ground truth (eval) and every predictor's
modes, and optionally the LiDAR scan read back from the recording the store was ingested from."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import StoreError
from ..eval.evaluate import EvalBatch, RecordingResult
from ..eval.prediction import Prediction
from ..labels.rasters import join_past_future
from ..shards.store import ShardStore
from ..sources import open_recording
from .foxglove import ExportFrame, FoxgloveExport


class StoreExporter:
    """Writes the frames of one store's batches as they come (bounded memory), then closes the MCAP.

    Args:
        path: the MCAP to write.
        store: the store the batches come from (BEV, keyframe poses and times).
        with_lidar: add each keyframe's scan, re-read from ``store.attrs["source"]["path"]``.
    """

    def __init__(self, path: Path | str, store: ShardStore, with_lidar: bool = False, image: str = "png"):
        self.store = store
        self.recording = _open_source(store) if with_lidar else None
        meta = {
            "store": str(store.path),
            "recording": str(store.attrs.get("source", {}).get("path", "")),
            "crs": str(store.attrs.get("crs", "")),
        }
        self.writer = FoxgloveExport(path, metadata=meta, image=image, crs=store.attrs.get("crs") or None, option="--export-mcap")

    def write(self, batch: EvalBatch, predictions: dict[str, Prediction]) -> None:
        """One frame per row of ``batch``; ``predictions`` maps each predictor's name to its output."""
        store, kf = self.store, batch.keyframe
        if kf is None:
            raise ValueError("exporting needs the keyframe rows of the batch")
        lo, hi = int(kf.min()), int(kf.max()) + 1
        t_ns = store.array("keyframes/t_ns")[lo:hi][kf - lo]
        poses = store.array("keyframes/pose")[lo:hi][kf - lo]
        bev = store.array("bev")[lo:hi][kf - lo] if store.has_bev else None
        scans = self._scans(kf)
        for i in range(len(batch)):
            self.writer.write(
                ExportFrame(
                    t_ns=int(t_ns[i]),
                    pose=poses[i],
                    route=join_past_future(batch.route_past[i], batch.route[i]),
                    predictions={name: (p.modes[i], p.probs[i]) for name, p in predictions.items()},
                    bev=bev[i] if bev is not None else None,
                    future=batch.future[i] if batch.future is not None else None,
                    past=batch.past[i],
                    points=scans[i] if scans is not None else None,
                    label=f"sample {int(batch.index[i])}" if batch.index is not None else f"keyframe {int(kf[i])}",
                )
            )

    def _scans(self, keyframes: np.ndarray) -> list[np.ndarray] | None:
        if self.recording is None:
            return None
        scan_index = self.store.read("keyframes/scan_index")[keyframes]
        if np.any(scan_index < 0):  # keyframes without a scan are never samples, nor predicted
            raise StoreError(f"{self.store.path}: keyframes {keyframes[scan_index < 0].tolist()} have no LiDAR scan to export")
        return [s.points for s in self.recording.read_scans(scan_index)]

    def close(self) -> dict[str, int]:
        """Messages written per topic."""
        return self.writer.close()

    def abort(self) -> None:
        """Drop the unfinished file."""
        self.writer.abort()


class ExportSink:
    """A :class:`StoreExporter` as one of predict's sinks (``toolkit.predict.Sink``): ``model``'s
    predictions per chunk; ``abort`` drops the MCAP even once it is closed, so a predict that fails
    after the export finished (the predictions file could not be closed) leaves neither file."""

    def __init__(self, exporter: StoreExporter, model: str):
        self.exporter, self.model = exporter, model
        self.path = exporter.writer.path
        self._closed = False

    def write(self, batch: EvalBatch, pred: Prediction) -> None:
        self.exporter.write(batch, {self.model: pred})

    def close(self) -> None:
        self.exporter.close()
        self._closed = True

    def abort(self) -> None:
        self.exporter.abort()
        if self._closed:
            self.path.unlink(missing_ok=True)


def lidar_source(store: ShardStore) -> Path:
    """The recording ``store`` was ingested from, which ``--with-lidar`` re-reads; refused in one
    line when the store has no scans or the recording is not there."""
    src = store.attrs.get("source", {}).get("path", "")
    if "keyframes/scan_index" not in store.group:
        raise StoreError(f"{store.path} has no LiDAR scans to export; drop --with-lidar")
    if not src or not Path(src).exists():
        raise StoreError(
            f"--with-lidar reads the scans from the recording {store.name} was ingested from, "
            f"{src or '(not recorded)'}, which is not there; drop --with-lidar or restore the recording"
        )
    return Path(src)


def _open_source(store: ShardStore):
    options = store.attrs.get("source", {}).get("options")  # read the scans the way ingest read them
    return open_recording(lidar_source(store), options)


def mcap_paths(path: Path, stores: list[ShardStore]) -> list[Path]:
    """``path`` for one store; ``<stem>-<store>.mcap`` beside it for several."""
    if len(stores) == 1:
        return [path]
    return [path.with_name(f"{path.stem}-{s.name}{path.suffix or '.mcap'}") for s in stores]


def export_results(
    path: Path,
    stores: list[ShardStore],
    models: list[tuple[str, list[RecordingResult]]],
    with_lidar: bool = False,
    chunk: int = 64,
    image: str = "png",
) -> list[Path]:
    """Eval's export: the first offset's predictions of every predictor, a frame per sample; one MCAP
    per store (:func:`mcap_paths`). All or nothing: when one cannot be written, those finished before it
    are removed too."""
    out: list[Path] = []
    try:
        for si, (store, target) in enumerate(zip(stores, mcap_paths(path, stores))):
            firsts = [(name, first) for name, results in models if (first := results[si].first) is not None]
            if not firsts:
                continue
            batch = firsts[0][1][0]
            exporter = StoreExporter(target, store, with_lidar, image)
            try:
                for a in range(0, len(batch), chunk):
                    rows = np.arange(a, min(a + chunk, len(batch)))
                    preds = {name: Prediction(f[1].modes[rows], f[1].probs[rows]) for name, f in firsts}
                    exporter.write(batch.take(rows), preds)
                exporter.close()
            except BaseException:
                exporter.abort()
                raise
            out.append(target)
    except BaseException:
        for done in out:
            done.unlink(missing_ok=True)
        raise
    return out
