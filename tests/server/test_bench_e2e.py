"""The end-to-end benchmark's machinery (benchmarks/e2e.py): a very short real run (server
subprocess, 2 clients in their own process, 1 s at 120 Hz on 127.0.0.1) and its counting
rules on synthetic records. No time bound is asserted anywhere: latencies only have to be
positive and finite."""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from benchmarks import e2e
from benchmarks.e2e_client import COLUMNS


def _rows(entries: list[tuple[int, int, int]], t0: float = 100.0) -> np.ndarray:
    """Records (client, stream, seq) with a 1 ms latency, 0.2 ms from t_send."""
    out = np.zeros((len(entries), len(COLUMNS)))
    c = {n: i for i, n in enumerate(COLUMNS)}
    for i, (client, stream, seq) in enumerate(entries):
        t_cap = t0 + seq / 120.0
        out[i, c["client"]], out[i, c["stream"]], out[i, c["seq"]] = client, stream, seq
        out[i, c["t_capture"]] = t_cap
        out[i, c["t_ingest"]] = t_cap + 1e-4
        out[i, c["t_retarget"]] = t_cap + 5e-4
        out[i, c["t_send"]] = t_cap + 8e-4
        out[i, c["t_recv"]] = t_cap + 1e-3
    return out


def test_analyse_counts_drops_gaps_and_duplicates() -> None:
    streams = ["child", "performer:p"]
    seqs = range(10, 20)  # measured: 10..19, sent = 10
    entries = [(0, s, q) for s in (0, 1) for q in seqs]  # client 0 got everything
    entries += [(1, 0, q) for q in seqs if q not in (12, 13, 17)]  # 3 missing, 2 runs
    entries += [(1, 1, q) for q in seqs] + [(1, 1, 15)]  # one duplicate
    entries += [(0, 0, 5), (1, 1, 25)]  # outside the measured range: ignored
    r = e2e.analyse(_rows(entries), streams, streams, 2, 10, 19, 120.0)
    assert r["sent"] == 10
    assert r["drops"] == 3 and r["drops_max_client"] == 3
    assert r["gaps"] == 2 and r["duplicates"] == 1
    assert r["received_min"] == pytest.approx(8.5) and r["received_mean"] == pytest.approx(9.25)
    assert r["poses"] == 20 + 7 + 11
    assert r["clients_kept_up"] == 2 and r["drops_kept_up"] == 3
    assert r["p50_ms"] == pytest.approx(1.0) and r["max_ms"] == pytest.approx(1.0)
    assert r["send_to_recv_mean_us"] == pytest.approx(200.0)
    assert r["udp_to_ingest_mean_us"] == pytest.approx(100.0)
    assert r["ingest_to_all_retargeted_mean_us"] == pytest.approx(400.0)


def test_analyse_a_client_that_does_not_keep_up() -> None:
    rows = _rows([(0, 0, q) for q in range(5)] + [(1, 0, q) for q in range(0, 5, 2)])
    c = COLUMNS.index("t_recv")
    rows[rows[:, 0] == 1, c] += 0.05  # 50 ms after t_send: slower than a 120 Hz frame
    rows[(rows[:, 0] == 0) & (rows[:, 2] == 4), c] += 0.05  # one stall does not count
    r = e2e.analyse(rows, ["a"], ["a"], 2, 0, 4, 120.0)
    assert r["clients_kept_up"] == 1 and r["drops_kept_up"] == 0 and r["drops"] == 2


def test_metrics_delta_means_and_drop_reasons() -> None:
    def page(n: int, total: float, slow: int) -> str:
        lines = ["# TYPE egonorm_stage_seconds histogram"]
        for le, cum in (("0.0001", n // 2), ("0.001", n), ("+Inf", n)):
            lines.append(f'egonorm_stage_seconds_bucket{{stage="send",le="{le}"}} {cum}')
        lines += [f'egonorm_stage_seconds_sum{{stage="send"}} {total}',
                  f'egonorm_stage_seconds_count{{stage="send"}} {n}',
                  f'egonorm_frames_dropped_total{{reason="client_slow"}} {slow}']
        return "\n".join(lines) + "\n"

    d = e2e.metrics_delta(page(10, 0.001, 1), page(110, 0.051, 4))
    assert d["stage_send_n"] == 100
    assert d["stage_send_mean_us"] == pytest.approx(500.0)
    assert d["stage_send_p99_le_us"] == pytest.approx(1000.0)
    assert d["server_dropped_client_slow"] == 3
    assert math.isnan(d["stage_retarget_mean_us"])


def test_cpu_seconds_of_this_process() -> None:
    sum(i * i for i in range(200_000))
    t = e2e.cpu_seconds(os.getpid())
    assert t is not None and t > 0


def test_contention_probes_on_linux() -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        drops = e2e.udp_drops(s.getsockname()[1])
    wait = e2e.runqueue_wait_seconds(os.getpid())
    if drops is None or wait is None:
        pytest.skip("no /proc/net/udp or /proc/<pid>/schedstat here")
    assert drops == 0 and wait >= 0


def test_generated_config_is_valid(tmp_path: Path) -> None:
    from egonorm_server.config import load_config

    cfg = load_config(e2e.write_config(tmp_path, ("child", "giant")), env={})
    assert [a.name for a in cfg.avatars] == ["child", "giant"]
    assert cfg.server.host == "127.0.0.1" and cfg.server.port == 0
    src = cfg.performers[0].source
    assert src.type == "udp" and src.port == 0 and src.host == "127.0.0.1"


def test_short_real_run(tmp_path: Path) -> None:
    out = io.StringIO()
    json_path = tmp_path / "e2e.json"
    records = e2e.run(client_counts=(2,), duration_s=1.0, avatars=("child",),
                      json_path=str(json_path), stream=out)
    text = out.getvalue()
    assert "p99 ms" in text and "where the time goes" in text
    assert len(records) == 1
    r = records[0]
    assert (r["clients"], r["avatars"], r["streams"], r["rate_hz"]) == (2, 1, 2, 120.0)
    assert r["sent"] == 120
    assert 0 < r["received_min"] <= r["received_mean"] <= r["sent"]
    # drops = what every (client, stream) pair did not get of the measured frames
    expect = r["clients"] * r["streams"] * (r["sent"] - r["received_mean"])
    assert r["drops"] == round(expect)
    assert r["poses"] == round(r["clients"] * r["streams"] * r["received_mean"]) \
        + r["duplicates"]
    assert 0 <= r["gaps"] <= r["drops"]
    assert 0 <= r["drops_kept_up"] <= r["drops"]
    assert 0 <= r["clients_kept_up"] <= r["clients"]
    for key in ("p50_ms", "p99_ms", "max_ms", "mean_ms"):
        assert math.isfinite(r[key]) and r[key] > 0, key
    assert r["p50_ms"] <= r["p99_ms"] <= r["max_ms"]
    assert math.isfinite(r["server_cpu_pct"]) and r["server_cpu_pct"] >= 0
    assert r["stage_retarget_n"] > 0 and r["stage_total_n"] > 0
    assert r["stage_retarget_mean_us"] > 0
    assert json.loads(json_path.read_text())[0]["sent"] == r["sent"]


def test_split_clients_over_targets_and_processes() -> None:
    split = e2e.split_clients
    assert split(1, 1, 32, 2) == [(0, 1)]
    assert split(32, 1, 32, 2) == [(0, 16), (0, 16)]  # one process per CPU
    assert split(128, 1, 32, 2) == [(0, 32)] * 4      # at most 32 per process
    assert split(33, 1, 32, 1) == [(0, 17), (0, 16)]
    assert split(3, 2, 32, 2) == [(0, 2), (1, 1)]
    for n, targets, per, cpus in [(1, 1, 32, 2), (100, 3, 16, 4), (7, 2, 2, 8), (256, 2, 32, 2)]:
        got = split(n, targets, per, cpus)
        assert sum(c for _, c in got) == n and all(0 < c <= per for _, c in got)
        assert len(got) >= min(n, cpus)
        assert sorted({t for t, _ in got}) == list(range(min(n, targets)))
