"""``topotraj inspect RUN --verify``: every checkpoint of a run folder read back and checked (format, keys,
checksums, finite weights), and run.json, config.toml and log.csv checked against last.pt. One verdict
per file: ``ok``, ``DAMAGED`` (cannot be used) or ``INCONSISTENT`` (readable, but disagrees with the rest)."""

from __future__ import annotations

import csv
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from topotraj.toolkit.errors import TopotrajError, reason

from .checkpoint import MODEL_KEYS, RESUME_KEYS, TMP_MARK, checkpoint_dir, checksum_problems, nonfinite_tensors, read_checkpoint

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@dataclass
class Verdict:
    path: Path
    ok: bool
    text: str  # "ok (…)", "DAMAGED: …", "INCONSISTENT: …", "note: …"


def verify_checkpoint(path: Path, require: tuple[str, ...] = MODEL_KEYS) -> tuple[Verdict, dict[str, Any] | None]:
    try:
        state = read_checkpoint(path)
    except TopotrajError as e:
        return Verdict(path, False, f"DAMAGED: {e}"), None
    missing = [k for k in require if k not in state]
    if missing:
        return Verdict(path, False, f"DAMAGED: no {', '.join(missing)}"), None
    problems = checksum_problems(state)
    if problems and problems != ["no checksums"]:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        return Verdict(path, False, f"DAMAGED: {problems[0]} fails its checksum{more}"), None
    bad = nonfinite_tensors(state["model"]) if isinstance(state["model"], dict) else ["model"]
    if bad:
        return Verdict(path, False, f"DAMAGED: non-finite weights in {len(bad)} tensors (first {bad[0]})"), None
    where = f"epoch {state.get('epoch')}" + (f", batch {state['batches_done']}" if state.get("batches_done") else "")
    sums = "format 1, no checksums to check" if problems else f"{len(state['checksums']) - 1} tensors match their checksums"
    return Verdict(path, True, f"ok ({where}; {sums}; weights finite)"), state


def _log_verdict(path: Path, last: dict | None) -> Verdict:
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        epochs = [int(float(r["epoch"])) for r in rows]
    except (OSError, csv.Error, KeyError, ValueError, TypeError) as e:
        return Verdict(path, False, f"DAMAGED: not a log of epochs ({reason(e, 100)})")
    if epochs != list(range(1, len(epochs) + 1)):
        return Verdict(path, False, f"INCONSISTENT: epochs {epochs[:8]} are not 1, 2, 3, …")
    if last is not None and len(epochs) != int(last["epoch"]):
        return Verdict(path, False, f"INCONSISTENT: {len(epochs)} rows, but last.pt has {last['epoch']} epochs done")
    return Verdict(path, True, f"ok ({len(epochs)} epochs)")


def verify_run(run_dir: Path) -> list[Verdict]:
    run_dir = Path(run_dir)
    out: list[Verdict] = []
    states: dict[str, dict] = {}
    ckpts = sorted(checkpoint_dir(run_dir).glob("*.pt"))
    if not ckpts:
        out.append(Verdict(checkpoint_dir(run_dir), False, "DAMAGED: no checkpoints (*.pt); the run never finished a step"))
    for p in ckpts:
        v, state = verify_checkpoint(p, RESUME_KEYS if p.name == "last.pt" else MODEL_KEYS)
        out.append(v)
        if state is not None:
            states[p.name] = state
    last, best = states.get("last.pt"), states.get("best.pt")
    if last is not None and best is not None and (last.get("best") or {}).get("epoch") not in (None, best.get("epoch")):
        out.append(
            Verdict(
                checkpoint_dir(run_dir) / "best.pt",
                False,
                f"INCONSISTENT: epoch {best.get('epoch')}, last.pt says the best is epoch {last['best']['epoch']}",
            )
        )
    for folder in (run_dir, checkpoint_dir(run_dir)):
        for tmp in sorted(folder.glob(f".*{TMP_MARK}*")) if folder.is_dir() else []:
            out.append(Verdict(tmp, True, "note: a temporary file of a killed run (the next train removes it)"))
    meta: dict | None = None
    try:
        meta = json.loads((run_dir / "run.json").read_text())
        if not isinstance(meta, dict) or "config" not in meta or "stores" not in meta:
            raise ValueError("no config or stores")
        if last is not None and meta["config"] != last.get("config"):
            out.append(Verdict(run_dir / "run.json", False, "INCONSISTENT: its config differs from last.pt's"))
        else:
            out.append(Verdict(run_dir / "run.json", True, f"ok ({meta.get('model')}, {len(meta['stores'])} training stores)"))
    except (OSError, ValueError) as e:
        out.append(Verdict(run_dir / "run.json", False, f"DAMAGED: {reason(e, 100)}"))
        meta = None
    try:
        cfg = tomllib.loads((run_dir / "config.toml").read_text())
        same = meta is None or json.loads(json.dumps(cfg)) == meta["config"]
        out.append(Verdict(run_dir / "config.toml", same, "ok" if same else "INCONSISTENT: differs from run.json's config"))
    except (OSError, tomllib.TOMLDecodeError) as e:
        out.append(Verdict(run_dir / "config.toml", False, f"DAMAGED: {reason(e, 100)}"))
    if (run_dir / "log.csv").exists() or (last is not None and int(last["epoch"]) > 0):
        out.append(_log_verdict(run_dir / "log.csv", last))
    return out
