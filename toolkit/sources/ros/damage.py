"""What is damaged in an MCAP file read by streaming, in one line each, and whether any message is lost.

An MCAP file is a data section (header, schemas, channels, chunks or messages, ending in a Data End
record), then an optional summary section (the index) and a footer that points to it. A file cut off
while it was written, or copied short, loses its end first:

- cut inside the data section: the complete messages before the cut are readable, the rest is lost.
  Ingest refuses such a file unless asked to salvage it (``topotraj ingest --salvage``), which keeps
  the complete messages and says so in the notes;
- data section complete (its Data End record read), summary section or footer cut off, zeroed or
  overwritten: no message is lost — the file is read by streaming, as an unindexed MCAP is, and accepted
  with a note that says exactly that.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"
FOOTER_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, record length, summary_start, summary_offset_start, summary_crc
OP_FOOTER = 0x02


@dataclass(frozen=True)
class DataSection:
    """How far a streaming read of an MCAP data section got.

    Attributes:
        complete: its Data End record (or, without one, the footer) was reached.
        messages: complete messages read.
        good_bytes: bytes from the start of the file read without error: the end of the data section when
            ``complete``, else the offset of the first record that could not be read.
        size: the file's size in bytes.
        cut: not complete because the file ends inside a record (else: a record there is corrupt).
        error: why reading stopped early ("Type: message"), "" when complete.
    """

    complete: bool
    messages: int
    good_bytes: int
    size: int
    cut: bool = False
    error: str = ""


def read_footer(path: Path) -> int | None:
    """``summary_start`` of the footer at the end of ``path`` (0: no summary), or None where the file does
    not end in an intact footer and magic."""
    size = path.stat().st_size
    if size < FOOTER_BYTES + len(MAGIC):
        return None
    with path.open("rb") as f:
        f.seek(size - FOOTER_BYTES - len(MAGIC))
        tail = f.read()
    op, length, summary_start, _, _ = struct.unpack_from("<BQQQI", tail)
    if tail[FOOTER_BYTES:] != MAGIC or op != OP_FOOTER or length != FOOTER_BYTES - 9:
        return None
    return int(summary_start)


def summary_damage(section: DataSection, summary_start: int | None, why: str) -> str:
    """One line on what is wrong with the summary section / footer of a file whose data section is complete.

    Args:
        section: the complete data section.
        summary_start: what :func:`read_footer` gives.
        why: the type of the error the summary raised (e.g. "RecordLengthLimitExceeded").
    """
    rest = section.size - section.good_bytes
    if rest <= 0:
        where = "the file ends right after its data section: the summary section and footer are missing"
    elif summary_start is None:
        where = f"the footer is missing or unreadable (the file is cut off or overwritten {rest} bytes after its data section)"
    else:
        where = (
            f"the footer is intact but the summary section it points to (byte {summary_start} on) is not valid "
            f"MCAP ({why}): zeroed or overwritten"
        )
    return (
        f"summary section unreadable: {where}; all {section.messages} messages of the data section were read "
        "(it is complete up to its Data End record), so no message is lost"
    )


def data_damage(section: DataSection) -> str:
    """One line on where an incomplete data section stops being readable."""
    if section.cut:
        where = (
            f"the data section is cut off: the file ({section.size} bytes) ends inside the record at byte {section.good_bytes}"
        )
    else:
        where = f"the data section is corrupt at byte {section.good_bytes} of {section.size} ({section.error})"
    return f"{where}, after {section.messages} complete messages"


def refusal(path: Path, section: DataSection) -> str:
    """The one-line reason ingest gives for a file whose data section is incomplete, and what to do."""
    return (
        f"{path}: {data_damage(section)}; the rest of the recording is lost — re-copy or re-export it, repair it "
        f"with `mcap recover`, or pass --salvage to ingest the {section.messages} complete messages (noted in the store)"
    )


def salvage_note(section: DataSection, counts: dict[str, int]) -> str:
    """What ``--salvage`` kept of an incomplete data section (``counts``: complete messages per topic) and lost."""
    kept = ", ".join(f"{t} {n}" for t, n in sorted(counts.items())) or "no topic"
    return (
        f"salvaged: kept the {section.messages} complete messages before byte {section.good_bytes} ({kept}); "
        f"whatever the file held from there on ({section.size - section.good_bytes} bytes) is lost"
    )


ROSBAG1_MAGIC = b"#ROSBAG V2.0\n"


def rosbag1_index_pos(path: Path) -> int | None:
    """``index_pos`` of a ROS1 bag's header record (0: the bag was never indexed), or None where the header
    cannot be read."""
    with path.open("rb") as f:
        head = f.read(4096)
    if not head.startswith(ROSBAG1_MAGIC) or len(head) < len(ROSBAG1_MAGIC) + 4:
        return None
    pos = len(ROSBAG1_MAGIC)
    (length,) = struct.unpack_from("<I", head, pos)
    pos += 4
    end = min(pos + length, len(head))
    while pos + 4 <= end:
        (n,) = struct.unpack_from("<I", head, pos)
        name, _, value = head[pos + 4 : pos + 4 + n].partition(b"=")
        if name == b"index_pos" and len(value) == 8:
            return int(struct.unpack("<Q", value)[0])
        pos += 4 + n
    return None


def rosbag1_damage(path: Path, index_unreadable: bool) -> str | None:
    """One line on a ROS1 bag whose index (the records at its end) is missing, lies past the end of the file
    or, with ``index_unreadable`` (what rosbags reported), is cut off or damaged; None where the header
    says nothing of the kind."""
    index_pos = rosbag1_index_pos(path)
    size = path.stat().st_size
    if index_pos is None:
        return None
    if index_pos == 0:
        return "the bag has no index (its recording was not closed)"
    if index_pos >= size:
        return f"the bag is cut off: its header puts the index at byte {index_pos}, but the file ends at byte {size}"
    if index_unreadable:
        return f"the bag's index (byte {index_pos} to the end at byte {size}) is cut off or damaged"
    return None


def rosbag1_refusal(path: Path, damage: str) -> str:
    """The one-line reason ingest gives for a ROS1 bag without a usable index, and what to do."""
    return (
        f"{path}: {damage}, so its messages cannot be located; pass --salvage to rebuild its index from the "
        "chunks that are complete (in a temporary copy; what is lost is noted in the store), or run "
        "`rosbag reindex` on a copy and ingest that"
    )
