"""The end-to-end benchmark's analysis (:mod:`benchmarks.e2e`): the latency and counts of
one setting's records (rows of :data:`benchmarks.e2e_client.COLUMNS`), what the clients'
kernel receive stamps split, the server's ``/metrics`` stage histograms between two
scrapes, and the fields that compare the records of one run. Pure functions of arrays and
text; nothing here runs a process or reads a clock.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from benchmarks.e2e_client import COLUMNS
from benchmarks.e2e_procs import PERFORMER
from benchmarks.stats import summary_us

STAGES: tuple[str, ...] = ("decode", "queue", "retarget", "send", "total")

_C = {name: i for i, name in enumerate(COLUMNS)}


# ----------------------------------------------------------------------------- metrics

_SAMPLE = re.compile(r'^(egonorm_[a-z_]+)(?:\{([^}]*)\})? (\S+)$')


def parse_metrics(text: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    """The ``egonorm_*`` samples of a Prometheus text page: (name, labels) -> value."""
    out: dict[tuple[str, tuple[tuple[str, str], ...]], float] = {}
    for line in text.splitlines():
        m = _SAMPLE.match(line)
        if not m:
            continue
        labels = tuple(sorted(re.findall(r'(\w+)="([^"]*)"', m.group(2) or "")))
        out[(m.group(1), labels)] = float(m.group(3).replace("+Inf", "inf"))
    return out


def metrics_delta(before: str, after: str) -> dict[str, float]:
    """Per-stage count, mean and histogram p99 (an upper bound: the first bucket edge that
    holds 99 % of the observations) [us], and drop counts by reason, between two scrapes of
    ``/metrics``."""
    a, b = parse_metrics(before), parse_metrics(after)

    def d(key: tuple[str, tuple[tuple[str, str], ...]]) -> float:
        return b.get(key, 0.0) - a.get(key, 0.0)

    def key(name: str, **labels: str) -> tuple[str, tuple[tuple[str, str], ...]]:
        return name, tuple(sorted(labels.items()))

    out: dict[str, float] = {}
    for stage in STAGES:
        n = d(key("egonorm_stage_seconds_count", stage=stage))
        s = d(key("egonorm_stage_seconds_sum", stage=stage))
        out[f"stage_{stage}_n"] = n
        out[f"stage_{stage}_mean_us"] = s / n * 1e6 if n else math.nan
        buckets = sorted((float(dict(lab)["le"]), d((name, lab))) for name, lab in b
                         if name == "egonorm_stage_seconds_bucket"
                         and dict(lab).get("stage") == stage)
        out[f"stage_{stage}_p99_le_us"] = next(
            (le * 1e6 for le, cum in buckets if n and cum >= 0.99 * n), math.nan)
    for reason in ("superseded", "old_seq", "client_slow", "bad_frame"):
        out[f"server_dropped_{reason}"] = d(key("egonorm_frames_dropped_total",
                                                reason=reason))
    return out


# ----------------------------------------------------------------------------- analysis

def analyse(rows: np.ndarray, streams: Sequence[str], subscribed: Sequence[str],
            clients: int, first: int, last: int, rate_hz: float) -> dict[str, Any]:
    """Latency and counts of the measured frames ``first..last`` (sequence numbers).

    Definitions (per client ``c`` and subscribed stream ``s``): ``received(c, s)`` = distinct
    measured sequence numbers received; a client's *received* = the mean of that over its
    streams (frames per stream, so ``<= sent``); its *drops* = sum over streams of
    ``sent - received(c, s)``; *gaps* = missing runs between consecutive received sequence
    numbers. A client *keeps up* when the median of its ``t_recv - t_send`` is at most one
    frame period. Latency = ``t_recv - t_capture`` of every received measured pose.
    """
    sent = last - first + 1
    seq = rows[:, _C["seq"]]
    m = rows[(seq >= first) & (seq <= last)]
    lat_s = m[:, _C["t_recv"]] - m[:, _C["t_capture"]]
    lat = summary_us(lat_s * 1e9)
    sidx = [streams.index(s) for s in subscribed]
    received, drops, gaps, dups, keeps = [], [], [], 0, []
    period = 1.0 / rate_hz
    for c in range(clients):
        mc = m[m[:, _C["client"]] == c]
        per_stream = []
        for s in sidx:
            q = np.sort(mc[mc[:, _C["stream"]] == s][:, _C["seq"]].astype(np.int64))
            u = np.unique(q)
            dups += int(q.size - u.size)
            per_stream.append(int(u.size))
            gaps.append(int(np.count_nonzero(np.diff(u) > 1)) if u.size else 0)
        received.append(float(np.mean(per_stream)))
        drops.append(int(sum(sent - n for n in per_stream)))
        deliver = mc[:, _C["t_recv"]] - mc[:, _C["t_send"]]
        keeps.append(bool(deliver.size) and float(np.median(deliver)) <= period)
    keep = np.array(keeps, dtype=bool)
    drops_a = np.array(drops, dtype=np.int64)

    def split(a: np.ndarray) -> tuple[float, float]:
        return (float(np.mean(a)) * 1e6, float(np.percentile(a, 99)) * 1e6) if a.size else (
            math.nan, math.nan)

    to_ingest = split(m[:, _C["t_ingest"]] - m[:, _C["t_capture"]])
    in_server = split(m[:, _C["t_send"]] - m[:, _C["t_ingest"]])
    to_client = split(m[:, _C["t_recv"]] - m[:, _C["t_send"]])
    hop = summary_us((m[:, _C["t_recv"]] - m[:, _C["t_send"]]) * 1e9)
    kernel = kernel_split(m)
    perf = m[m[:, _C["stream"]] == streams.index(f"performer:{PERFORMER}")] \
        if f"performer:{PERFORMER}" in streams else m[:0]
    retarget = split(perf[:, _C["t_retarget"]] - perf[:, _C["t_ingest"]])
    return {
        "poses": int(m.shape[0]), "p50_ms": lat["median_us"] / 1e3,
        "p99_ms": lat["p99_us"] / 1e3, "max_ms": lat["max_us"] / 1e3,
        "mean_ms": lat["mean_us"] / 1e3, "sent": sent,
        "received_min": float(min(received)) if received else 0.0,
        "received_mean": float(np.mean(received)) if received else 0.0,
        "drops": int(drops_a.sum()), "drops_max_client": int(drops_a.max(initial=0)),
        "gaps": int(sum(gaps)), "duplicates": dups,
        "clients_kept_up": int(keep.sum()), "drops_kept_up": int(drops_a[keep].sum()),
        "udp_to_ingest_mean_us": to_ingest[0], "udp_to_ingest_p99_us": to_ingest[1],
        "ingest_to_send_mean_us": in_server[0], "ingest_to_send_p99_us": in_server[1],
        "send_to_recv_mean_us": to_client[0], "send_to_recv_p99_us": to_client[1],
        "send_to_recv_p50_us": hop["median_us"],
        "ingest_to_all_retargeted_mean_us": retarget[0],
        "ingest_to_all_retargeted_p99_us": retarget[1],
        **kernel,
    }


def kernel_split(m: np.ndarray) -> dict[str, float]:
    """What the clients' kernel receive stamps (``t_kernel``, NaN when a client has none)
    say about the received poses ``m`` (rows of :data:`COLUMNS`): the latency to the
    client's socket (``kernel_p50_ms``/``kernel_p99_ms``, ``t_kernel - t_capture``), its
    two sides ``send_to_kernel_*_us`` (the server's fan-out up to this client and the
    loopback) and ``kernel_to_recv_*_us`` (the client process: waking up, the
    connections it served first, the WebSocket parse), and ``fanout_span_*_us``: per frame,
    the last client's ``t_kernel`` less the first's (how long the server's writes of one
    frame took, seen from the receivers). All NaN without stamps."""
    keys = ("kernel_p50_ms", "kernel_p99_ms", "send_to_kernel_p50_us",
            "send_to_kernel_p99_us", "kernel_to_recv_p50_us", "kernel_to_recv_p99_us",
            "fanout_span_p50_us", "fanout_span_p99_us")
    k = m[np.isfinite(m[:, _C["t_kernel"]])] if m.size else m
    if not k.shape[0]:
        return dict.fromkeys(keys, math.nan)
    tk = k[:, _C["t_kernel"]]
    seqs, inv = np.unique(k[:, _C["seq"]], return_inverse=True)
    lo = np.full(seqs.size, np.inf)
    hi = np.full(seqs.size, -np.inf)
    np.minimum.at(lo, inv, tk)
    np.maximum.at(hi, inv, tk)

    def pcts(a: np.ndarray, scale: float) -> list[float]:
        return [float(np.percentile(a, 50)) * scale, float(np.percentile(a, 99)) * scale]

    vals = (pcts(tk - k[:, _C["t_capture"]], 1e3) + pcts(tk - k[:, _C["t_send"]], 1e6)
            + pcts(k[:, _C["t_recv"]] - tk, 1e6) + pcts(hi - lo, 1e6))
    return dict(zip(keys, vals, strict=True))


def derive(records: list[dict[str, Any]]) -> None:
    """Add the fields that compare records of one run: ``server_cpu_us_per_client`` (the
    server's CPU per frame above the 1-client direct record's, per further client) and
    ``nats_hop_p50_ms`` / ``nats_hop_p99_ms`` (a relayed record's ``t_send`` -> receive
    percentiles less the direct record's at the same client count: what NATS and the relay
    add; NaN without a direct record)."""
    direct = {r["clients"]: r for r in records if not r.get("relays")}
    one = direct.get(1)
    for r in records:
        r["server_cpu_us_per_client"] = (
            (r["server_cpu_us_per_frame"] - one["server_cpu_us_per_frame"]) / (r["clients"] - 1)
            if one is not None and r["clients"] > 1 and not r.get("relays") else math.nan)
        d = direct.get(r["clients"])
        if r.get("relays") and d is not None:
            r["nats_hop_p50_ms"] = (r["send_to_recv_p50_us"] - d["send_to_recv_p50_us"]) / 1e3
            r["nats_hop_p99_ms"] = (r["send_to_recv_p99_us"] - d["send_to_recv_p99_us"]) / 1e3
        else:
            r["nats_hop_p50_ms"] = r["nats_hop_p99_ms"] = math.nan
