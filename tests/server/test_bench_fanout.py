"""The fan-out cost benchmark (benchmarks/fanout.py): a short real run of the hub's flush
with real clients in their own process, and the client-side cost loop. No time bound is
asserted: the costs only have to be positive and finite, the counts exact."""

from __future__ import annotations

import asyncio
import io
import json
import math
from contextlib import redirect_stdout
from pathlib import Path

import msgpack

from benchmarks import fanout


def test_pose_message_has_the_protocol_fields() -> None:
    m = msgpack.unpackb(fanout.pose_message("child", 7))
    assert m["type"] == "pose" and m["avatar"] == "child" and m["seq"] == 7
    assert len(m["rot"]) == 4 * 4 * fanout.JOINTS and len(m["pos"]) == 3 * 4 * fanout.JOINTS


def test_server_cost_short_real_run() -> None:
    frames = 40
    r = asyncio.run(asyncio.wait_for(fanout._server_cost(3, True, frames, 240.0), 120))
    assert r["clients"] == 3 and r["frames"] == frames - min(frames // 10, 60)
    total = frames * 3 * len(fanout.STREAMS)
    assert 0 < r["poses_sent"] <= total and r["poses_sent"] + r["poses_dropped"] <= total
    for key in ("flush_cpu_p50_us", "flush_wall_p50_us", "flush_cpu_us_per_client"):
        assert math.isfinite(r[key]) and r[key] > 0, key
    # process CPU time comes in clock ticks (10 ms): a short run may read 0
    assert math.isfinite(r["reader_cpu_us_per_message"]) and r["reader_cpu_us_per_message"] >= 0


def test_main_prints_and_writes_json(tmp_path: Path) -> None:
    out = io.StringIO()
    with redirect_stdout(out):
        assert fanout.main(["--clients", "2", "--frames", "20", "--rate", "240",
                            "--no-bundle", "--json", str(tmp_path / "f.json")]) == 0
    text = out.getvalue()
    assert "websockets parse" in text and "server, 2 clients, 5 messages" in text
    recs = json.loads((tmp_path / "f.json").read_text())
    assert [r["kind"] for r in recs] == ["client_cost", "fanout"]
    assert recs[0]["parse_us"] > 0 and recs[0]["decode_record_us"] > 0
    assert recs[1]["bundle"] is False
