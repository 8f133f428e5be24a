"""What ``train`` does to its ``--out`` folder before and around training: the writer lock, whether the
folder may be started, restarted or resumed, the comparison of a resume with the run it continues,
and log.csv."""

from __future__ import annotations

import csv
import io
import json
import shutil
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from topotraj.toolkit.errors import ConfigError, StoreError, reason
from topotraj.toolkit.files import exclusive_lock

from .checkpoint import checkpoint_dir, remove_temporaries, write_text

LOCK_SUFFIX = ".lock"


def lock_path(out: Path) -> Path:
    return Path(out).with_name(Path(out).name + LOCK_SUFFIX)


@contextmanager
def run_lock(out: Path) -> Iterator[Path]:
    """Hold the run folder's writer lock (``<out>.lock`` beside it, as stores have); a second ``train``
    into the same ``--out`` is refused at once. Stale temporary files of a killed run are removed."""
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        lock = lock_path(out)
        open(lock, "a").close()
    except OSError as e:
        raise StoreError(f"cannot write beside {out} ({reason(e, 100)}); choose a writable --out folder") from None

    def busy() -> Exception:
        return StoreError(
            f"{out} is being written by another topotraj train (lock {lock.name} is held); "
            "wait for it to finish or choose another --out"
        )

    with exclusive_lock(lock, busy):
        remove_temporaries(out)
        yield lock


def read_run(out: Path) -> dict | None:
    """The run.json of ``out`` (None when there is none); a damaged one is one line."""
    path = Path(out) / "run.json"
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
        if not isinstance(doc, dict) or not isinstance(doc.get("config"), dict) or not isinstance(doc.get("stores"), list):
            raise ValueError("no config or stores")
    except (OSError, ValueError) as e:
        raise StoreError(f"{path} is unreadable ({reason(e, 100)}); start a new --out (the run cannot be continued)") from None
    return doc


def has_checkpoint(out: Path) -> bool:
    return (checkpoint_dir(out) / "last.pt").exists()


def prepare_run_folder(out: Path, resume: bool) -> tuple[bool, str | None]:
    """Whether to resume, and a note to show. A folder that holds a run with a checkpoint is resumed
    only with ``--resume``; a run that never completed a checkpoint (killed in its first epoch) starts
    again, with or without ``--resume``; anything else non-empty is refused."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise StoreError(f"--out {out} is a file; pass a folder for the run (it is created when missing)")
    started = (out / "run.json").exists()
    if started and not has_checkpoint(out):
        _remove_run_files(out)
        return False, f"{out} holds a run that stopped before its first checkpoint; starting it again"
    if resume:
        if not started:
            raise StoreError(f"--resume: {out} holds no training run (no run.json) to continue; start without --resume")
        return True, None
    if started:
        raise StoreError(f"{out} already holds a training run; pass --resume to continue it, or choose another --out")
    if out.exists() and any(out.iterdir()):
        raise StoreError(f"{out} exists and is not empty; choose a new --out folder so nothing is overwritten")
    return False, None


RUN_FILES = ("log.csv", "run.json", "config.toml")
RUN_FOLDERS = ("checkpoints", "tensorboard")  # the optional TensorBoard events too


def _remove_run_files(out: Path) -> None:
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
    for folder in RUN_FOLDERS:
        shutil.rmtree(out / folder, ignore_errors=True)


def forget_unstarted_run(out: Path, made: bool) -> None:
    """After a run failed (a bad store, a divergence) before its first checkpoint: remove what it wrote, and
    ``out`` itself where it ``made`` it and it is now empty, so that nothing is left behind. A run with a
    checkpoint is kept (it resumes)."""
    out = Path(out)
    if has_checkpoint(out):
        return
    _remove_run_files(out)
    if made:
        try:
            out.rmdir()
        except OSError:  # not empty (files of the user's), or gone
            pass


def _store_diff(kind: str, before: list[dict], now: list[dict]) -> str | None:
    """What changed in a list of store identities: other stores, or the same names with other content."""
    if [s["sha256"] for s in before] == [s["sha256"] for s in now]:
        return None
    names_a, names_b = [s["name"] for s in before], [s["name"] for s in now]
    if names_a == names_b:
        changed = [f"{a['name']} (sha256 {a['sha256'][:12]}… → {b['sha256'][:12]}…)" for a, b in zip(before, now) if a != b]
        return f"{kind if len(changed) > 1 else kind.replace('stores', 'store')} {', '.join(changed)} changed content since the run started"
    return f"{kind}: {', '.join(names_a) or 'none'} → {', '.join(names_b) or 'none'}"


# What may change when a run is resumed (named in one line); everything else cannot change mid-run.
CHANGEABLE_TRAIN = ("lr", "grad_clip", "weight_decay", "threads", "workers", "val_batch_size")
CHANGEABLE_SECTIONS = ("loss", "augment")
FIXED_WHY = {
    "model": "the weights are those of the model the run started with",
    "grid": "the model was built for the run's grid",
    "train.epochs": "the one-cycle schedule spans the run's epochs; --until E stops earlier",
    "train": "the schedule, the sample order and the numerics were fixed when the run started",
}


@dataclass(frozen=True)
class Change:
    """One config value a resume changes: ``key`` (``section.name``), the run's value and the new one."""

    key: str
    before: Any
    after: Any

    def __str__(self) -> str:
        return f"{self.key} changed {_fmt(self.before)} → {_fmt(self.after)}"


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else repr(v)


def config_diffs(before: dict, after: dict) -> list[Change]:
    """Every value that differs between two config documents (``profile``, a label, is not compared)."""
    out = []
    for sec in sorted((set(before) | set(after)) - {"profile"}):
        a, b = before.get(sec), after.get(sec)
        if isinstance(a, dict) and isinstance(b, dict):
            out += [Change(f"{sec}.{k}", a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        elif a != b:
            out.append(Change(sec, a, b))
    return out


def changeable(key: str) -> bool:
    section, _, name = key.partition(".")
    return section in CHANGEABLE_SECTIONS or (section == "train" and name in CHANGEABLE_TRAIN)


def _why(key: str) -> str:
    return FIXED_WHY.get(key) or FIXED_WHY.get(key.partition(".")[0], "it was fixed when the run started")


def check_resume(previous: dict, now: dict, out: Path) -> list[Change]:
    """The changes a resume makes to the run's config (``previous``: run.json with the checkpoint's config;
    ``now``: what this command resolved), allowed ones returned; a change that cannot be made mid-run (model,
    grid, schedule, other stores) is refused in one line naming the values and why."""
    changes = config_diffs(previous["config"], now["config"])
    fixed = [c for c in changes if not changeable(c.key)]
    refused = [f"{c.key}: {_fmt(c.before)} → {_fmt(c.after)}" for c in fixed]
    for kind, key in (("training stores", "stores"), ("validation stores", "val_stores")):
        d = _store_diff(kind, previous.get(key, []), now.get(key, []))
        if d:
            refused.append(d)
    if refused:
        whys = list(dict.fromkeys(_why(c.key) for c in fixed)) + (
            ["a run trains on its own stores"] if len(refused) > len(fixed) else []
        )
        raise ConfigError(
            f"--resume {out}: {'; '.join(refused[:6])} cannot change mid-run ({'; '.join(whys)}); "
            "leave those flags out to continue with the run's own settings, or start a new --out"
        )
    return [c for c in changes if changeable(c.key)]


def write_log(path: Path, rows: list[dict[str, float]]) -> None:
    """log.csv from the rows a checkpoint carries (atomically: it always matches last.pt)."""
    if not rows:
        Path(path).unlink(missing_ok=True)
        return
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    write_text(Path(path), buf.getvalue())


def read_log(path: Path, epochs: int) -> list[dict[str, float]]:
    """The rows of an existing log.csv up to ``epochs`` (for checkpoints of format 1, which carry no log)."""
    try:
        with open(path, newline="") as f:
            rows = [{k: float(v) for k, v in r.items() if v not in (None, "")} for r in csv.DictReader(f)]
    except (OSError, csv.Error, ValueError):
        return []
    return [r for r in rows if r.get("epoch", 0) <= epochs]
