"""Bags whose message definitions rosbags cannot read on every topic: skip those topics, read the rest.

rosbags' ``AnyReader`` registers the definition of every connection when it opens a bag and refuses the
whole bag when one fails: a ROS 2 (Iron and later) service-event topic such as
``/node/get_parameters/_service_event`` of type ``rcl_interfaces/srv/GetParameters_Event`` parses, but
registers under another name, so its type hash cannot be checked; a definition in a syntax rosbags does not
parse fails outright. Such topics are never ones ingest needs (it reads PointCloud2, NavSatFix, Imu,
Odometry and TFMessage), so :class:`SkippingAnyReader` leaves them out, says which and why in
``skipped``, and reads the rest of the bag.

``SkippingAnyReader._open`` is rosbags 0.11's ``AnyReader._open`` with one change: a connection whose
definition cannot be registered or whose hash does not match is skipped instead of failing the bag
(``tests/test_verdicts.py`` pins it on bags written by rosbags' own writer). Import this module where
rosbags is needed, not at start (rosbags is slow to import).
"""

from __future__ import annotations

from typing import Any

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore

from ...errors import reason

DEFINITION_ERRORS = (TypesysError, KeyError, ValueError, AssertionError, IndexError)
"""What registering one connection's definition raises when rosbags cannot read it."""


def connection_types(c: Connection) -> dict[str, Any]:
    """The types (name → field definitions) that connection ``c``'s message definition declares."""
    if c.msgdef.format == MessageDefinitionFormat.MSG:
        return dict(get_types_from_msg(c.msgdef.data, c.msgtype))
    sep = "=" * 80 + "\n"
    out: dict[str, Any] = {}
    if c.msgdef.data.startswith(f"{sep}IDL: "):
        for part in c.msgdef.data.split(sep)[1:]:
            _, idl = part.split("\n", 1)
            out.update(get_types_from_idl(idl))
    else:
        out.update(get_types_from_idl(c.msgdef.data))
    return out


class SkippingAnyReader(AnyReader):
    """``AnyReader`` that skips the connections whose message definitions it cannot read.

    ``skipped``: topic → (message type, messages listed, why), filled on :meth:`open`.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.skipped: dict[str, tuple[str, int, str]] = {}

    def _open(self) -> None:
        assert self.stack
        for reader in self.readers:
            self.stack.enter_context(reader)
        connections = [y for x in self.readers for y in x.connections]
        typs: dict[str, Any] = {}
        digests: dict[str, str] = {}
        bad: dict[int, str] = {}  # id(connection) → why
        definitions = [c for c in connections if c.msgdef.format != MessageDefinitionFormat.NONE]
        if definitions:
            for c in definitions:
                try:
                    typs.update(connection_types(c))
                except DEFINITION_ERRORS as e:
                    bad[id(c)] = f"its definition does not parse ({reason(e, 120)})"
                    continue
                if c.digest:
                    digests[c.msgtype] = c.digest
        elif self.default_typestore:
            typs.update(self.default_typestore.fielddefs)
        elif connections:
            raise AnyReaderError("Bag contains no type definitions. Instantiate AnyReader with a default_typestore argument.")
        typestore = get_typestore(Stores.EMPTY)
        typestore.register(typs)
        func = typestore.hash_rihs01 if self.is2 else (lambda x: typestore.generate_msgdef(x)[1])
        for msgtype, digest in digests.items():
            try:
                have = func(msgtype)
                why = None if have == digest else f"its type hash {have} is not the recorded {digest}"
            except DEFINITION_ERRORS as e:
                why = f"rosbags cannot register its type ({reason(e, 120)})"
            if why:
                bad.update({id(c): why for c in connections if c.msgtype == msgtype})
        for c in connections:
            if id(c) in bad:
                _, count, _ = self.skipped.get(c.topic, (c.msgtype, 0, ""))
                self.skipped[c.topic] = (c.msgtype, count + max(int(c.msgcount), 0), bad[id(c)])
        self.connections = [c for c in connections if id(c) not in bad]
        self.typestore = typestore
