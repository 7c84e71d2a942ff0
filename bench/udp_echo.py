"""Raw UDP echo round trip between two Python processes on loopback (the lockstep's floor)."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

ECHO = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
s.settimeout(10.0)
print(s.getsockname()[1], flush=True)
while True:
    try:
        data, addr = s.recvfrom(2048)
    except socket.timeout:
        break
    if data == b"quit":
        break
    s.sendto(data, addr)
"""


def echo_round_trip_us(n: int = 20000, size: int = 60) -> float:
    """Median round trip in µs of n datagrams of `size` bytes, one at a time."""
    proc = subprocess.Popen([sys.executable, "-c", ECHO], stdout=subprocess.PIPE, text=True)
    try:
        port = int(proc.stdout.readline())
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(2.0)
        payload = bytes(size)
        dest = ("127.0.0.1", port)
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            s.sendto(payload, dest)
            s.recvfrom(2048)
            times.append(time.perf_counter() - t0)
        s.sendto(b"quit", dest)
        times.sort()
        return times[len(times) // 2] * 1e6
    finally:
        proc.wait(5)


if __name__ == "__main__":
    print(f"raw UDP echo round trip: {echo_round_trip_us():.1f} µs (median)")
