"""Wait for an egonorm server or relay on 127.0.0.1:PORT, then read poses from it (used by
.ci/container). Exits 1 with one line on failure."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
import urllib.request

import msgpack
from websockets.asyncio.client import connect


def health(port: int, token: str) -> dict[str, object]:
    req = urllib.request.Request(f"http://127.0.0.1:{port}/healthz",
                                 headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(req, timeout=5) as resp:  # noqa: S310 (loopback)
        out: dict[str, object] = json.loads(resp.read())
    return out


async def poses(port: int, token: str, n: int) -> list[int]:
    async with connect(f"ws://127.0.0.1:{port}/ws?token={token}", compression=None) as ws:
        hello = msgpack.unpackb(await ws.recv())
        if hello.get("type") != "hello":
            raise RuntimeError("the first message is not a hello")
        seqs: list[int] = []
        while len(seqs) < n:
            msg = msgpack.unpackb(await asyncio.wait_for(ws.recv(), 30))
            if msg.get("type") == "pose" and msg.get("avatar") == "child":
                seqs.append(int(msg["seq"]))
        return seqs


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--token", required=True)
    p.add_argument("--poses", type=int, default=5)
    p.add_argument("--relay", action="store_true", help="wait until the relay is not stale")
    p.add_argument("--timeout", type=float, default=300.0)
    a = p.parse_args()
    end = time.monotonic() + a.timeout
    while True:
        try:
            h = health(a.port, a.token)
            if not a.relay or h.get("stale") is False:
                break
        except OSError:
            pass
        if time.monotonic() > end:
            print(f"container check: nothing healthy on port {a.port} after {a.timeout:.0f} s",
                  file=sys.stderr)
            return 1
        time.sleep(0.5)
    seqs = asyncio.run(poses(a.port, a.token, a.poses))
    if seqs != sorted(seqs) or len(set(seqs)) != len(seqs):
        print(f"container check: poses out of order on port {a.port}: {seqs}", file=sys.stderr)
        return 1
    print(f"container check: port {a.port} ({h.get('role', 'server')}): poses {seqs}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
