"""MAVLink packet boundaries in a datagram, from the headers alone (no CRC, no decoding)."""

from __future__ import annotations

__all__ = ["packet_spans"]

_MAGIC_V1, _MAGIC_V2 = 0xFE, 0xFD
_SIGNED = 0x01


def packet_spans(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of each whole packet laid back to back in data.

    Stops at the first byte that does not start a packet, or at a packet cut
    short; the caller's codec counts and drops what is left.
    """
    spans = []
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == _MAGIC_V2 and n - i >= 10:
            end = i + 12 + data[i + 1] + (13 if data[i + 2] & _SIGNED else 0)
        elif magic == _MAGIC_V1 and n - i >= 6:
            end = i + 8 + data[i + 1]
        else:
            end = n + 1
        if end > n:
            spans.append((i, n))  # not a whole packet: the codec will say why
            break
        spans.append((i, end))
        i = end
    return spans
