"""CRC-16/CCITT-FALSE of a 20-byte frame: ``binascii.crc_hqx`` (what hil/protocol.py uses)
against the table-driven Python loop it replaced.

    .venv/bin/python bench/crc16.py

Prints the time per call of each and their ratio, measured in this run.
"""

from __future__ import annotations

import binascii
import timeit


def _table() -> tuple[int, ...]:
    out = []
    for b in range(256):
        c = b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        out.append(c & 0xFFFF)
    return tuple(out)


TABLE = _table()


def crc_table_loop(data: bytes) -> int:
    c = 0xFFFF
    for b in data:
        c = ((c << 8) & 0xFFFF) ^ TABLE[(c >> 8) ^ b]
    return c


def main() -> None:
    data = bytes(range(1, 21))
    assert crc_table_loop(data) == binascii.crc_hqx(data, 0xFFFF)
    assert binascii.crc_hqx(b"123456789", 0xFFFF) == 0x29B1
    n = 200_000
    loop = min(timeit.repeat(lambda: crc_table_loop(data), number=n, repeat=5)) / n
    hqx = min(timeit.repeat(lambda: binascii.crc_hqx(data, 0xFFFF), number=n, repeat=5)) / n
    print(f"20 bytes: table loop {loop * 1e6:.2f} us, binascii.crc_hqx {hqx * 1e6:.2f} us "
          f"({loop / hqx:.0f}x faster)")


if __name__ == "__main__":
    main()
