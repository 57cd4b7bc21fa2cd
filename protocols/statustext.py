"""STATUSTEXT longer than its 50-byte field: MAVLink 2's chunked form, both ways.

MAVLink 2 (common.xml STATUSTEXT, extensions `id`, `chunk_seq`): a text of more than 50 bytes is
sent as several messages with the same nonzero `id` and `chunk_seq` 0, 1, ...; every chunk but
the last fills the 50 bytes, the last is shorter (NUL-terminated). A text of exactly n x 50
bytes gets an empty last chunk, so the receiver knows it ended. A text that fits is one message
with id 0, as before. QGroundControl and PX4 read this form; `Joiner` is ours (the ground's
onboard-message log, the dashboard). Pure: no clock, no I/O.
"""

from __future__ import annotations

CHUNK = 50  # bytes of STATUSTEXT.text


def chunks(text: str, msg_id: int) -> list[tuple[bytes, int, int]]:
    """(text bytes, id, chunk_seq) of the messages that carry `text` (UTF-8); msg_id (1..65535)
    is used only when it takes more than one message."""
    b = text.encode("utf-8")
    if len(b) <= CHUNK:
        return [(b, 0, 0)]
    if not 1 <= msg_id <= 0xFFFF:
        raise ValueError(f"STATUSTEXT id must be in 1..65535 for a chunked text, got {msg_id}")
    parts = [b[i:i + CHUNK] for i in range(0, len(b), CHUNK)]
    if len(parts[-1]) == CHUNK:
        parts.append(b"")
    if len(parts) > 256:
        parts = parts[:255] + [b""]  # chunk_seq is a uint8: the text is cut, still terminated
    return [(p, msg_id, i) for i, p in enumerate(parts)]


class Joiner:
    """Reassemble chunked STATUSTEXT: `add(t, severity, text, id, chunk_seq)` returns the whole
    (t of its first chunk, severity, text) once a text is complete, else None. A chunk lost on the
    link gives what arrived, marked "[...]" where chunks are missing, when the text ends (or when
    the same id starts anew)."""

    def __init__(self) -> None:
        self._open: dict[int, tuple[float, int, dict[int, str]]] = {}

    def add(self, t: float, severity: int, text: str | bytes, msg_id: int = 0,
            chunk_seq: int = 0) -> tuple[float, int, str] | None:
        s = text.decode("utf-8", "replace") if isinstance(text, bytes) else str(text)
        s = s.split("\x00", 1)[0]
        if not msg_id:
            return t, int(severity), s
        t0, sev, parts = self._open.get(msg_id, (t, int(severity), {}))
        if chunk_seq == 0 and parts:  # a new text with a reused id: close the old one
            self._open.pop(msg_id)
            t0, sev, parts = t, int(severity), {}
        parts[int(chunk_seq)] = s
        if len(s.encode("utf-8")) < CHUNK:  # the last chunk
            self._open.pop(msg_id, None)
            n = max(parts) + 1
            return t0, sev, "".join(parts.get(i, "[...]") for i in range(n))
        self._open[msg_id] = (t0, sev, parts)
        return None
