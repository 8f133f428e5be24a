"""What ``train`` does to its ``--out`` folder before and around training: the writer lock, whether the
folder may be started, restarted or resumed, the comparison of a resume with the run it continues,
and log.csv."""

from __future__ import annotations

import csv
import io
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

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


def check_resume(previous: dict, now: dict, out: Path) -> None:
    """Refuse a resume whose config or data differ from the run's, saying what differs."""
    diffs = []
    for sec in sorted(set(previous["config"]) | set(now["config"])):
        a, b = previous["config"].get(sec), now["config"].get(sec)
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += [f"{sec}.{k}: {a.get(k)!r} → {b.get(k)!r}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        elif a != b:
            diffs.append(f"{sec}: {a!r} → {b!r}")
    for kind, key in (("training stores", "stores"), ("validation stores", "val_stores")):
        d = _store_diff(kind, previous.get(key, []), now.get(key, []))
        if d:
            diffs.append(d)
    if diffs:
        raise ConfigError(
            f"--resume {out}: the run was started with other settings ({'; '.join(diffs[:6])}); "
            "resume with the original ones or start a new --out"
        )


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
