"""Foxglove messages as protobuf, with Foxglove's official schemas (the ``foxglove-schemas-protobuf`` package).

:mod:`.foxglove` builds every message as a plain dict shaped like Foxglove's JSON Schemas; this module turns
such a dict into the protobuf message of the same name (its constructor, after rewriting Foxglove's
``{sec, nsec}`` times into ``Timestamp``/``Duration`` fields).
Byte fields (a compressed image, a packed point cloud) are given as ``bytes`` and stored as bytes, not base64.

An MCAP channel of protobuf messages names its schema by the message's full name ("foxglove.SceneUpdate")
and stores the ``FileDescriptorSet`` of its .proto file and every file it imports (:func:`schema_data`), so a
reader needs nothing but the file to decode it (the ``mcap-protobuf-support`` decoder, Foxglove, ``mcap cat``).
"""

from __future__ import annotations

import importlib
from functools import cache
from typing import Any

from google.protobuf.descriptor import FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message import Message

_TIME_KEYS = {"timestamp"}
_DURATION_KEYS = {"lifetime"}


@cache
def message_class(name: str) -> type[Message]:
    """The protobuf class of Foxglove schema ``name`` ("SceneUpdate", "LocationFix", …)."""
    module = importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2")
    return getattr(module, name)


def full_name(name: str) -> str:
    """The MCAP schema name of ``name``: the message's full protobuf name, e.g. "foxglove.SceneUpdate"."""
    return message_class(name).DESCRIPTOR.full_name


@cache
def schema_data(name: str) -> bytes:
    """Serialized ``FileDescriptorSet`` of the schema ``name``: its file after every file it imports."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        for dep in fd.dependencies:
            add(dep)
        if fd.name not in seen:
            seen.add(fd.name)
            fd.CopyToProto(fds.file.add())

    add(message_class(name).DESCRIPTOR.file)
    return fds.SerializeToString()


def _proto_fields(obj: Any, key: str = "") -> Any:
    """A Foxglove JSON-Schema-shaped value as protobuf constructor arguments: Foxglove's ``{sec, nsec}`` times
    become ``Timestamp``/``Duration`` fields ``{seconds, nanos}``; everything else (numbers, enums as ints,
    strings, bytes, nested dicts and lists) the protobuf runtime takes as it is."""
    if isinstance(obj, dict):
        if key in _TIME_KEYS | _DURATION_KEYS and set(obj) == {"sec", "nsec"}:
            return {"seconds": int(obj["sec"]), "nanos": int(obj["nsec"])}
        return {k: _proto_fields(v, k) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_proto_fields(v, key) for v in obj]
    return obj


def to_protobuf(name: str, message: dict) -> Message:
    """The protobuf message ``name`` with the content of ``message`` (a dict shaped like its JSON Schema).

    Built by the message constructor (nested dicts and lists of dicts become sub-messages, in the protobuf
    runtime's C code): an unknown field raises ``ValueError``, a wrong type ``TypeError``.
    """
    return message_class(name)(**_proto_fields(message))
