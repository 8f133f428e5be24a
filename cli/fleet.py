"""``label``, ``eval`` and ``predict`` over many stores on an engine (``--engine local|process|ray``): one job per
store, as ``ingest`` runs one per recording (:mod:`topotraj.toolkit.engine`).

A job is a top-level function of this module (process and Ray workers import it by name) that returns its
store's result or a :class:`StoreFailure`: a store that fails (a corrupt chunk, a remote store ``label`` cannot
swap) does not stop the others, and the command ends with one ``failed:`` line per such store and a summary
line, exit 1 — the same as ingest. Progress events (``sink``) reach the command's bars in this process.

Predictors are opened once per worker process (:func:`predictors`); in this process the command's own are
reused, so ``--engine local`` (and the default, ``process`` with one worker) scores exactly as before, a
generative model's sampling included. In other processes a generative model samples from its own seeded
stream per worker, so its numbers differ from a local run's by sampling noise; deterministic predictors
(every non-generative one) agree across engines.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

from rich.markup import escape

from topotraj.toolkit.errors import TopotrajError

from ._common import err_console, fail

if TYPE_CHECKING:
    from topotraj.models.predictor import NamedPredictor
    from topotraj.toolkit.engine import Engine
    from topotraj.toolkit.eval.evaluate import EvalConfig, RecordingResult


JOB_ERRORS = (TopotrajError, OSError)
"""What fails one store of a batch, not the batch (as ``toolkit.ingest.RECORDING_ERRORS``)."""


@dataclass
class StoreFailure:
    store: str
    message: str


@dataclass(frozen=True)
class PredictorSpec:
    """How to open the predictors of a job (picklable, unlike the predictors)."""

    models: tuple[str, ...]
    device: str = "cpu"
    batch_size: int = 64
    overrides: tuple[str, ...] = ()
    seed: int = 0


_predictors: dict[PredictorSpec, list[NamedPredictor]] = {}
"""This process's predictors per spec (the command seeds it with its own, see :func:`keep_predictors`)."""


def keep_predictors(spec: PredictorSpec, opened: list[NamedPredictor]) -> None:
    _predictors[spec] = opened


def predictors(spec: PredictorSpec) -> list[NamedPredictor]:
    if spec not in _predictors:
        from topotraj.models.predictor import open_predictor

        _predictors[spec] = [
            open_predictor(m, spec.device, spec.batch_size, list(spec.overrides), spec.seed) for m in spec.models
        ]
    return _predictors[spec]


def _failure(store: Any, e: BaseException) -> StoreFailure:
    text = str(e)
    return StoreFailure(str(store), text if str(store) in text else f"{store}: {text}")


def run_jobs(engine: Engine, jobs: Sequence[Any], sink: Callable[..., None] | None = None) -> list[Any]:
    """The jobs' results in order; a job the engine lost becomes a :class:`StoreFailure`."""
    from topotraj.toolkit.engine import JobLost

    out = engine.run(jobs, sink)
    return [StoreFailure(r.label, f"{r.label}: {r.message}") if isinstance(r, JobLost) else r for r in out]


def report_failures(results: Sequence[Any], what: str, where: str) -> None:
    """One ``failed:`` line per failed store, then the summary line and exit 1 when any failed; a command on one
    store that failed says only why (one line), as before the engine."""
    failures = [r for r in results if isinstance(r, StoreFailure)]
    if len(results) == 1 and failures:
        fail(failures[0].message)
    for f in failures:
        err_console.print(f"[bold red]failed:[/] {escape(f.message)}", highlight=False, soft_wrap=True)
    if failures:
        done = len(results) - len(failures)
        fail(f"{len(failures)} of {len(results)} store(s) failed (listed above); {done} {what} {where}")


# ---- label ------------------------------------------------------------------------------------------


def label_job(path: Any, map_path: Path, spacing: float | None, include_current: bool | None, sink: Any) -> int | StoreFailure:
    """Relabel one store against the map at ``map_path``; its new sample count."""
    from topotraj.toolkit.maps.io import load_map
    from topotraj.toolkit.relabel import relabel_store

    try:
        topomap = _maps.get(map_path) or _maps.setdefault(map_path, load_map(map_path))
        return relabel_store(
            path, topomap, spacing, include_current, progress=lambda stage, done, total: sink(str(path), stage, done, total)
        )
    except JOB_ERRORS as e:
        return _failure(path, e)


_maps: dict[Path, Any] = {}


# ---- eval -------------------------------------------------------------------------------------------


def eval_job(path: Any, spec: PredictorSpec, config: EvalConfig, sink: Any) -> list[RecordingResult] | StoreFailure:
    """Every predictor of ``spec`` on the store at ``path``; ``sink("eval", predictor, samples)`` as they go."""
    from topotraj.toolkit.eval.evaluate import check_finite, evaluate_store, load_batch
    from topotraj.toolkit.shards.store import ShardStore

    try:
        store = ShardStore(path)
        batch = load_batch(store, config.num_points)
        out = []
        for k, p in enumerate(predictors(spec)):

            def predict(b: Any, p: NamedPredictor = p, k: int = k) -> Any:
                pred = p.predict(b)
                if p.learned is None:  # trained models check their own output, naming the checkpoint
                    check_finite(pred, b, f"predictor {p.label}", "its inputs (past, route) in this store are incomplete")
                sink("eval", k, len(b))
                return pred

            out.append(detached(evaluate_store(store, predict, config, batch)))
        return out
    except JOB_ERRORS as e:
        return _failure(path, e)


def detached(res: RecordingResult, store: Any = None) -> RecordingResult:
    """``res`` with its first batch pointing at ``store``: None to send it to another process (an open store
    does not pickle), the command's own store when it comes back (pictures and exports read it)."""
    from dataclasses import replace

    if res.first is not None:
        res.first = (replace(res.first[0], store=store), res.first[1])
    return res


# ---- predict ----------------------------------------------------------------------------------------


def predict_job(path: Any, spec: PredictorSpec, map_path: Path | None, out: Path, sink: Any) -> tuple[int, int] | StoreFailure:
    """The first predictor of ``spec`` on the store at ``path`` (map: ``map_path`` or the store's own), written
    to ``out``; (keyframes predicted, keyframes without a scan)."""
    from topotraj.toolkit.maps.io import load_map
    from topotraj.toolkit.predict import header, open_sink, predict_store
    from topotraj.toolkit.shards.store import ShardStore

    try:
        store = ShardStore(path)
        mp = map_path or store_map(store)
        if mp is None:
            raise TopotrajError(f"{path}: its map is not at the path it was ingested with; pass --map MAP")
        topomap = _maps.get(mp) or _maps.setdefault(mp, load_map(mp))
        p = predictors(spec)[0]
        if p.learned is not None:
            p.learned.check_store(store)
        meta = header(store, topomap, p.label, p.run)
        n = predict_store(store, topomap, p.predict, [open_sink(out, meta)], spec.batch_size, None, lambda d, _: None)
        sink("predict", str(path), n)
        return n, int(meta["keyframes_without_scan"])
    except JOB_ERRORS as e:
        return _failure(path, e)


def store_map(store: Any) -> Path | None:
    """The map a labelled store was labelled against, where it still is at that path."""
    attrs = store.attrs.get("map") or {}
    path = Path(attrs.get("path", "")) if attrs.get("path") else None
    return path if path is not None and path.exists() else None
