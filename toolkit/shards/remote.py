"""Shard stores on object storage (``s3://``, ``gs://``, ``az://``), through obstore and zarr's own
``zarr.storage.ObjectStore`` (docs/scaling.md says why obstore rather than fsspec, with the figures).

A :class:`RemotePath` names a prefix in a bucket, the way a :class:`~pathlib.Path` names a folder:
``RemotePath.parse("s3://bucket/shards") / "drive.zarr"``. It carries its storage options (endpoint,
credentials; the standard ``AWS_*`` environment variables fill in the rest) and, for readers, a local
read-through cache (:mod:`.cache`), so it can be pickled into a process or Ray worker whole.

Object storage has no rename and no flock, so (docs/scaling.md):
- a remote store is written in place under ``<name>.zarr/`` and is complete once its root ``zarr.json``
  carries ``complete: true`` — that object is written last, in one PUT, and a PUT is atomic (a reader sees
  the old object or the new one);
- one writer per store is a lease object ``<name>.zarr.lock`` created with a conditional PUT
  (``If-None-Match: *``), renewed while the writer works and taken over only once it has expired (or,
  on the writer's own machine, once its process is gone).
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from datetime import timedelta
from typing import Any, Iterator

from ..errors import StorageError, reason

DEFAULT_CACHE_BYTES = 20 * 1024**3
"""Default bound of ``--cache-dir`` (``--cache-size`` changes it); here, not in :mod:`.cache`, because
the CLI's flags need it without importing zarr (tests/test_cli_startup.py)."""

SCHEMES = ("s3", "gs", "az")
"""URL schemes of object storage; ``file://`` URLs are local paths."""

ENV_OPTIONS = {
    "AWS_ACCESS_KEY_ID": "access_key_id",
    "AWS_SECRET_ACCESS_KEY": "secret_access_key",
    "AWS_SESSION_TOKEN": "session_token",
    "AWS_ENDPOINT_URL": "endpoint",
    "AWS_REGION": "region",
}
"""The standard environment variables read for ``s3://`` (obstore reads them too; named here so the
options a worker receives are the driver's)."""


@dataclass(frozen=True)
class RemotePath:
    """``scheme://bucket/key`` (key without leading or trailing ``/``), its storage options and cache."""

    url: str
    options: tuple[tuple[str, str], ...] = ()
    cache_dir: str | None = None
    cache_bytes: int = 0
    _scheme: str = field(default="", compare=False, repr=False)

    @staticmethod
    def parse(url: str, options: dict[str, str] | None = None) -> RemotePath:
        scheme, _, rest = url.partition("://")
        bucket, _, key = rest.strip("/").partition("/")
        if scheme not in SCHEMES or not bucket:
            raise StorageError(f"{url} is not an object storage URL; use s3://BUCKET/PREFIX (or gs://, az://)")
        merged = {opt: os.environ[env] for env, opt in ENV_OPTIONS.items() if os.environ.get(env)} if scheme == "s3" else {}
        merged.update(options or {})  # the driver's settings travel with the path to every worker
        return RemotePath(f"{scheme}://{bucket}" + (f"/{key.strip('/')}" if key else ""), tuple(sorted(merged.items())))

    @property
    def scheme(self) -> str:
        return self.url.partition("://")[0]

    @property
    def bucket(self) -> str:
        return self.url.partition("://")[2].partition("/")[0]

    @property
    def key(self) -> str:
        """The prefix inside the bucket ('' for the bucket's root)."""
        return self.url.partition("://")[2].partition("/")[2]

    @property
    def name(self) -> str:
        return self.key.rpartition("/")[2]

    @property
    def parent(self) -> RemotePath:
        return replace(
            self, url=f"{self.scheme}://{self.bucket}" + (f"/{self.key.rpartition('/')[0]}" if "/" in self.key else "")
        )

    def __truediv__(self, child: str) -> RemotePath:
        child = str(child).strip("/")
        return replace(self, url=f"{self.url}/{child}" if child else self.url)

    def with_name(self, name: str) -> RemotePath:
        return self.parent / name

    def with_cache(self, cache_dir: str | None, cache_bytes: int) -> RemotePath:
        return replace(self, cache_dir=cache_dir, cache_bytes=cache_bytes)

    def __str__(self) -> str:
        return self.url

    def __fspath__(self) -> str:  # pragma: no cover - guards against os.* on a URL
        raise TypeError(f"{self.url} is on object storage, not a local path")


Location = Any
"""A store location: :class:`pathlib.Path` or :class:`RemotePath` (typed loosely where both pass)."""


def is_remote(path: Any) -> bool:
    return isinstance(path, RemotePath)


def parse_location(text: Any, options: dict[str, str] | None = None) -> Any:
    """A CLI path: :class:`RemotePath` for ``s3://``/``gs://``/``az://``, a local Path for ``file://`` and
    plain paths."""
    from pathlib import Path

    if isinstance(text, (RemotePath, Path)):
        return text
    text = str(text)
    if text.startswith("file://"):
        return Path(text[len("file://") :])
    if "://" in text:
        return RemotePath.parse(text, options)
    return Path(text)


def parse_storage_options(pairs: list[str] | None) -> dict[str, str]:
    """``--storage-option k=v`` pairs as a dict; a pair without ``=`` is refused in one line."""
    out: dict[str, str] = {}
    for pair in pairs or []:
        k, sep, v = pair.partition("=")
        if not sep or not k.strip():
            raise StorageError(f"--storage-option {pair!r} is not KEY=VALUE (e.g. endpoint=http://127.0.0.1:9000)")
        out[k.strip()] = v.strip()
    return out


# ---- obstore handles -------------------------------------------------------------------------------

_stores: dict[tuple, Any] = {}
_stores_lock = threading.Lock()


def _config(path: RemotePath) -> tuple[dict[str, str], dict[str, Any]]:
    """(store config, client options): the environment's standard variables, then ``path.options``."""
    config = {opt: os.environ[env] for env, opt in ENV_OPTIONS.items() if os.environ.get(env)} if path.scheme == "s3" else {}
    config.update(dict(path.options))
    client: dict[str, Any] = {"timeout": "60s", "connect_timeout": "5s"}
    if config.get("endpoint", "").startswith("http://"):
        client["allow_http"] = True
    for k in ("allow_http", "timeout", "connect_timeout"):
        if k in config:
            client[k] = config.pop(k)
    return config, client


def bucket_store(path: RemotePath, prefix: str = "") -> Any:
    """The obstore store of ``path``'s bucket, rooted at ``prefix`` (one per process, configuration and prefix)."""
    config: Any
    client: Any
    config, client = _config(path)
    key = (path.scheme, path.bucket, prefix, tuple(sorted(config.items())), tuple(sorted(client.items())), os.getpid())
    with _stores_lock:
        if key not in _stores:
            from obstore.store import from_url

            retry: Any = {"max_retries": 2, "retry_timeout": timedelta(seconds=10)}
            url = f"{path.scheme}://{path.bucket}" + (f"/{prefix}" if prefix else "")
            _stores[key] = from_url(url, config=config, client_options=client, retry_config=retry)
        return _stores[key]


def _obj(path: RemotePath, name: str = "") -> str:
    """The object key of ``name`` under ``path``."""
    return "/".join(p for p in (path.key, name.strip("/")) if p)


def explain(path: RemotePath, e: BaseException) -> StorageError:
    """One line on why object storage at ``path`` failed: endpoint, bucket or credentials."""
    text = str(e)
    low = text.split("Debug source", 1)[0].lower()  # obstore appends its error chain; the first part says it
    endpoint = dict(_config(path)[0]).get("endpoint", "the default endpoint")
    if "nosuchbucket" in low or "bucket does not exist" in low or "specified bucket does not exist" in low:
        why = f"bucket {path.bucket} does not exist at {endpoint}; create it or fix the URL"
    elif any(s in low for s in ("invalidaccesskeyid", "signaturedoesnotmatch", "accessdenied", "forbidden", "403", "401")):
        why = "the credentials were refused; check AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY (or --storage-option)"
    elif any(s in low for s in ("connect", "dns", "timed out", "timeout", "unreachable", "refused")):
        why = f"the endpoint {endpoint} cannot be reached; check AWS_ENDPOINT_URL (or --storage-option endpoint=...)"
    else:
        why = reason(e, 200)
    return StorageError(f"{path}: {why}")


def _call(path: RemotePath, fn: Any, *args: Any, **kwargs: Any) -> Any:
    """``fn(*args)`` with object-storage failures as one :func:`explain` line (not-found passes through)."""
    from obstore.exceptions import AlreadyExistsError, NotFoundError, PreconditionError

    try:
        return fn(*args, **kwargs)
    except (NotFoundError, FileNotFoundError, AlreadyExistsError, PreconditionError, StorageError):
        raise
    except Exception as e:
        raise explain(path, e) from None


def check_bucket(path: RemotePath) -> None:
    """Raise :class:`StorageError` when the bucket of ``path`` cannot be listed (endpoint, bucket, credentials)."""
    import obstore
    from obstore.exceptions import NotFoundError

    try:
        _call(path, lambda: obstore.list_with_delimiter(bucket_store(path), prefix=_obj(path) or None))
    except (NotFoundError, FileNotFoundError) as e:
        raise explain(path, e) from None


def read_bytes(path: RemotePath, name: str = "") -> bytes | None:
    """The object ``name`` under ``path``; None when it does not exist."""
    import obstore
    from obstore.exceptions import NotFoundError

    try:
        return bytes(_call(path, lambda: obstore.get(bucket_store(path), _obj(path, name)).bytes()))
    except (NotFoundError, FileNotFoundError):
        return None


def exists(path: RemotePath, name: str = "") -> bool:
    import obstore
    from obstore.exceptions import NotFoundError

    try:
        _call(path, obstore.head, bucket_store(path), _obj(path, name))
        return True
    except (NotFoundError, FileNotFoundError):
        return False


def write_bytes(path: RemotePath, name: str, data: bytes) -> None:
    import obstore

    _call(path, obstore.put, bucket_store(path), _obj(path, name), data)


def list_keys(path: RemotePath) -> set[str]:
    """Every object key under the prefix ``path``, relative to it."""
    import obstore
    from obstore.exceptions import NotFoundError

    prefix = _obj(path)

    def listing() -> set[str]:  # the listing is lazy: its requests (and failures) come while it is read
        out: set[str] = set()
        for batch in obstore.list(bucket_store(path), prefix=f"{prefix}/" if prefix else None):
            for meta in batch:
                out.add(meta["path"][len(prefix) + 1 :] if prefix else meta["path"])
        return out

    try:
        return _call(path, listing)
    except (NotFoundError, FileNotFoundError) as e:
        raise explain(path, e) from None


def list_children(path: RemotePath) -> list[str]:
    """Names directly under ``path`` (objects and prefixes), sorted."""
    import obstore

    prefix = _obj(path)
    got = _call(path, obstore.list_with_delimiter, bucket_store(path), prefix=f"{prefix}/" if prefix else None)
    names = [p.rstrip("/").rpartition("/")[2] for p in got["common_prefixes"]]
    names += [o["path"].rpartition("/")[2] for o in got["objects"]]
    return sorted(set(names))


def delete_tree(path: RemotePath, first: str | None = None) -> None:
    """Delete every object under ``path`` (``first`` before the others: a root ``zarr.json``, so the
    store stops looking like one at once)."""
    import obstore

    store = bucket_store(path)
    if first is not None and exists(path, first):
        _call(path, obstore.delete, store, _obj(path, first))
    keys = [_obj(path, k) for k in list_keys(path)]
    for i in range(0, len(keys), 500):
        _call(path, obstore.delete, store, keys[i : i + 500])


def zarr_store(path: RemotePath, read_only: bool) -> Any:
    """zarr's ObjectStore over the prefix ``path`` (through the read-through cache when ``path`` has one)."""
    from zarr.storage import ObjectStore

    store = ObjectStore(bucket_store(path, _obj(path)), read_only=read_only)
    if read_only:  # whole objects, kept in memory (and in the cache folder when there is one)
        from .cache import CachedStore

        return CachedStore(store, path, path.cache_dir, path.cache_bytes)
    return store


# ---- the writer lease --------------------------------------------------------------------------------

LEASE_TTL_S = float(os.environ.get("TOPOTRAJ_LEASE_TTL_S", "60"))
"""How long a writer's lease lasts without renewal (renewed every third of it); a lease left by a writer
that died is taken over after this (at once on the writer's own machine once its process is gone)."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _stale(lease: dict[str, Any]) -> bool:
    """True when ``lease`` can be taken over: expired, or held by a process of this machine that is gone."""
    if float(lease.get("expires", 0)) < time.time():
        return True
    return lease.get("host") == socket.gethostname() and not _pid_alive(int(lease.get("pid", -1)))


def _lease_body(token: str, ttl: float) -> bytes:
    return json.dumps(
        {"token": token, "host": socket.gethostname(), "pid": os.getpid(), "expires": time.time() + ttl}, sort_keys=True
    ).encode()


def _put_create(path: RemotePath, name: str, data: bytes) -> bool:
    """PUT ``name`` only if it does not exist (``If-None-Match: *``); False when it does."""
    import obstore
    from obstore.exceptions import AlreadyExistsError, PreconditionError

    try:
        _call(path, obstore.put, bucket_store(path), _obj(path, name), data, mode="create")
        return True
    except (AlreadyExistsError, PreconditionError):
        return False


def _put_replace(path: RemotePath, name: str, data: bytes, e_tag: str) -> bool:
    """PUT ``name`` only if it still is the version ``e_tag`` (``If-Match``); False when it changed."""
    import obstore
    from obstore.exceptions import AlreadyExistsError, NotFoundError, PreconditionError

    try:
        _call(path, obstore.put, bucket_store(path), _obj(path, name), data, mode={"e_tag": e_tag})
        return True
    except (AlreadyExistsError, PreconditionError, NotFoundError, FileNotFoundError):
        return False


def _read_lease(path: RemotePath, name: str) -> tuple[dict[str, Any], str] | None:
    """(lease, its e_tag), or None when there is none."""
    import obstore
    from obstore.exceptions import NotFoundError

    try:
        got = _call(path, obstore.get, bucket_store(path), _obj(path, name))
    except (NotFoundError, FileNotFoundError):
        return None
    try:
        body = json.loads(bytes(got.bytes()))
    except ValueError:
        body = {}
    return body, str(got.meta.get("e_tag"))


@contextmanager
def store_lease(final: RemotePath, ttl_s: float | None = None) -> Iterator[RemotePath]:
    """Hold the one-writer lease of the remote store ``final``: the object ``<name>.zarr.lock`` beside
    it, created with a conditional PUT (two writers: exactly one PUT succeeds), renewed by a daemon
    thread every third of its lifetime, deleted on exit. A second writer gets a :class:`StoreError` at
    once unless the lease it finds is stale (expired, or its process on this machine is gone); a stale
    lease is replaced with a PUT conditional on its ETag (``If-Match``), so of two writers taking over
    one stale lease, one wins."""
    from ..errors import StoreError

    ttl = float(ttl_s if ttl_s is not None else LEASE_TTL_S)
    check_bucket(final.parent)
    parent, name = final.parent, final.name + ".lock"
    token = uuid.uuid4().hex
    if not _put_create(parent, name, _lease_body(token, ttl)):
        held = _read_lease(parent, name)
        taken = False
        if held is None:
            taken = _put_create(parent, name, _lease_body(token, ttl))
        elif _stale(held[0]):
            taken = _put_replace(parent, name, _lease_body(token, ttl), held[1])
        if not taken:
            owner = held[0] if held else {}
            raise StoreError(
                f"{final} is being written by another topotraj ingest or label (lease {parent}/{name} held by "
                f"{owner.get('host', '?')} pid {owner.get('pid', '?')}); wait for it to finish or write to another -o prefix"
            )
    stop = threading.Event()

    def renew() -> None:
        while not stop.wait(ttl / 3):
            try:
                write_bytes(parent, name, _lease_body(token, ttl))
            except Exception:  # a missed renewal only shortens the lease; the next one may work
                pass

    thread = threading.Thread(target=renew, name="lease-renew", daemon=True)
    thread.start()
    try:
        yield parent / name
    finally:
        stop.set()
        thread.join()
        held = _read_lease(parent, name)
        if held is not None and held[0].get("token") == token:
            import obstore

            _call(parent, obstore.delete, bucket_store(parent), _obj(parent, name))
