"""End-to-end latency: mocap datagram sent -> pose received by every WebSocket client.

``egonorm bench e2e [--quick] [--json FILE]`` (``python -m benchmarks.e2e --help`` has a few
more knobs). Everything runs on this machine over loopback (127.0.0.1), as three kinds of
process:

- the **server**: the real ``egonorm serve`` (a subprocess of this one) with a generated
  configuration in a temporary directory: one performer ``p`` on the skeleton of the bundled
  CMU clip (31 joints) fed by a native UDP source on an ephemeral port, 4 avatars (child,
  ogre, longarms, giant, method ``egonorm``), WebSocket + HTTP on an ephemeral port. It is
  started once and serves every setting;
- the **clients**: :mod:`benchmarks.e2e_client` processes (at most
  :data:`CLIENTS_PER_PROCESS` connections each and at least one process per usable CPU;
  websockets' protocol in one selector loop per process, or its asyncio client with
  ``client_kind="asyncio"``), so they share neither the server's event loop nor its CPU
  accounting. Every client receives every stream (the 4 avatars and ``performer:p``), as
  the browser viewer does by default, and decodes every message;
- the **sender**: this process, emitting native msgpack frames (``encode_frame``) at
  120 Hz paced on ``time.monotonic``. The frame's ``t`` field is patched with
  ``time.monotonic()`` immediately before ``sendto``, and the server copies it into every
  pose as ``t_capture``.

Scheduling: the server and each client process are started in a session of their own
(``start_new_session``), as a service and remote viewers would be. With Linux's autogroup
scheduling (``/proc/sys/kernel/sched_autogroup_enabled``) CPU time is shared between
sessions first, so this keeps the benchmark's own processes from competing inside one
share, and it is also why ``nice`` cannot put them ahead of other sessions' jobs;
``realtime`` (:mod:`benchmarks.e2e_sched`) can, as a diagnostic.

Clock: on Linux ``time.monotonic()`` is ``CLOCK_MONOTONIC``, a single system-wide clock, so
the clients' receive time minus the sender's ``t_capture`` is a true latency across
processes (and the server's ``t_ingest`` / ``t_send`` stamps, same clock, split it). This only
holds on one machine; across hosts these numbers would be meaningless.

Per setting (a client count) the sender first sends :data:`WARMUP_S` of frames that are not
measured, then ``duration`` seconds of measured frames (a contiguous range of sequence
numbers); then every client drains until it has the last frame on every stream. Reported:
latency of every received pose of the measured frames (p50 / p99 / max; ``t_recv -
t_capture``, the client application's receive time: the goal is judged on it), the same
to the client's socket (``t_kernel - t_capture``, the kernel's receive stamp, with the
light client) and its split into the server's fan-out and the client process, frames sent,
frames received per client (per stream, min and mean), drops (a measured frame a client
never received on a stream; total, and for the clients that keep up), the server's CPU
(process CPU time / wall time over the measured window; 100 % = one core), the clients' CPU,
and where the time goes: the client-side split of each pose's latency from its stamps, and
the server's ``/metrics`` stage histograms (``egonorm_stage_seconds``) scraped before and
after the setting (so they include the warm-up frames). Contention is reported too: the
time the server's event-loop thread was runnable but waited for a CPU (other processes,
``/proc/<pid>/schedstat``), datagrams the kernel dropped on the server's UDP socket
(``/proc/net/udp``), and the server's own drop counters by reason.

*A client that keeps up* is one whose own side is not the bottleneck: the median delay
from the server writing a pose to the client receiving it (``t_recv - t_send``) is at most
one frame period (1/rate), i.e. it consumes poses as fast as they come (occasional stalls
allowed). Its drops are the server's doing. The issue's goal is p99 <= 2 ms with 32
clients and <= 4 ms with 128 (:data:`GOALS`), and no drops for clients that keep up; it is
reported, never asserted: this benchmark never fails on a number.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from benchmarks.e2e_analysis import (  # noqa: F401  (re-exported for tests and tools)
    STAGES,
    analyse,
    derive,
    kernel_split,
    metrics_delta,
    parse_metrics,
)
from benchmarks.e2e_client import CLIENT_KINDS
from benchmarks.e2e_nats import NatsServer, RelayProcess
from benchmarks.e2e_procs import (  # noqa: F401  (re-exported for tests and tools)
    AVATARS,
    CLIENTS_PER_PROCESS,
    PERFORMER,
    RATE_HZ,
    REPO,
    SKELETON,
    WARMUP_S,
    ClientProcess,
    Sender,
    ServerProcess,
    cpu_seconds,
    runqueue_wait_seconds,
    udp_drops,
    write_config,
)
from benchmarks.e2e_sched import PRIORITY, REALTIME_MODES, normal_self, set_fifo, set_fifo_self
from benchmarks.stats import table

#: the issue's goal: clients -> p99 [ms] (and no drops for clients that keep up)
GOALS: dict[int, float] = {32: 2.0, 128: 4.0}



# ----------------------------------------------------------------------------- settings

@dataclass(frozen=True)
class Setting:
    """One measured configuration."""

    clients: int
    duration_s: float
    rate_hz: float = RATE_HZ


def split_clients(n: int, targets: int, per_process: int,
                  min_processes: int = 1) -> list[tuple[int, int]]:
    """(target index, client count) per client process: ``n`` clients spread evenly over
    ``targets`` endpoints (the server, or the relays), then over processes: at most
    ``per_process`` each, and at least ``min_processes`` processes in all while there are
    that many clients (the benchmark passes the usable CPUs: one process alone would leave
    the other CPUs idle while it works through its connections)."""
    out = []
    per_target = -(-max(1, min_processes) // targets)
    for t in range(targets):
        share = n // targets + (1 if t < n % targets else 0)
        if share <= 0:
            continue
        k = max(-(-share // per_process), min(per_target, share))
        out += [(t, share // k + (1 if i < share % k else 0)) for i in range(k)]
    return out


def measure(server: ServerProcess, sender: Sender, setting: Setting, workdir: Path,
            avatars: Sequence[str], subscribe: Sequence[str] = (),
            clients_per_process: int = CLIENTS_PER_PROCESS,
            bundle: bool = True, relays: Sequence[RelayProcess] = (),
            client_kind: str = "lite", realtime: str = "none") -> dict[str, Any]:
    """Run one setting against a started server (its clients on ``relays`` when given);
    returns its record. With ``realtime = "all"`` the client processes run under
    SCHED_FIFO (:mod:`benchmarks.e2e_sched`)."""
    n = setting.clients
    urls = [r.ws_url for r in relays] or [server.ws_url]
    counts = split_clients(n, len(urls), clients_per_process, usable_cpus())
    procs: list[ClientProcess] = []
    try:
        first = 0
        for k, (target, c) in enumerate(counts):
            procs.append(ClientProcess(urls[target], c, first,
                                       workdir / f"clients-{n}-{k}.npz", subscribe,
                                       bundle, client_kind))
            first += c
        for p in procs:
            p.wait_ready()
            if realtime == "all":
                set_fifo(p.pid, PRIORITY["client"])
        time.sleep(0.2)
        before = server.get("/metrics")
        load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
        warm = round(WARMUP_S * setting.rate_hz)
        measured = max(1, round(setting.duration_s * setting.rate_hz))
        mark: dict[str, float | None] = {}
        pids = [server.pid, *(p.pid for p in procs), *(r.pid for r in relays)]

        def at(i: int) -> None:
            if i == warm or i == warm + measured:
                tag = "0" if i == warm else "1"
                mark["wall" + tag] = time.monotonic()
                for j, pid in enumerate(pids):
                    mark[f"cpu{tag}_{j}"] = cpu_seconds(pid)
                mark["wait" + tag] = runqueue_wait_seconds(server.pid)

        drops0 = udp_drops(server.udp[1])
        s_first, s_last = sender.send(warm + measured, setting.rate_hz, at)
        first_measured, last_measured = s_first + warm, s_last
        for p in procs:
            p.stop(last_measured)
        results = [p.result() for p in procs]
        drops1 = udp_drops(server.udp[1])
        after = server.get("/metrics")
    finally:
        for p in procs:
            p.kill()
    rows = np.concatenate([r["rows"] for r in results])
    streams = [str(s) for s in results[0]["streams"]]
    subscribed = list(subscribe) or streams
    rec: dict[str, Any] = {"kind": "e2e", "clients": n, "avatars": len(avatars),
                           "streams": len(subscribed), "rate_hz": setting.rate_hz,
                           "duration_s": setting.duration_s}
    rec.update(analyse(rows, streams, subscribed, n, first_measured, last_measured,
                       setting.rate_hz))
    wall0, wall1 = mark.get("wall0"), mark.get("wall1")
    wall = (wall1 - wall0) if wall0 is not None and wall1 is not None else math.nan

    def pct(j: int) -> float:
        c0, c1 = mark.get(f"cpu0_{j}"), mark.get(f"cpu1_{j}")
        return 100.0 * (c1 - c0) / wall if c0 is not None and c1 is not None else math.nan

    rec["server_cpu_pct"] = pct(0)
    rec["server_cpu_us_per_frame"] = rec["server_cpu_pct"] / 100.0 * 1e6 / setting.rate_hz
    rec["messages_per_frame"] = n * len(subscribed)
    w0, w1 = mark.get("wait0"), mark.get("wait1")
    rec["server_runqueue_wait_pct"] = (100.0 * (w1 - w0) / wall if w0 is not None
                                       and w1 is not None else math.nan)
    rec["udp_kernel_drops"] = (drops1 - drops0 if drops0 is not None and drops1 is not None
                               else -1)
    rec["client_cpu_pct"] = float(sum(pct(j) for j in range(1, 1 + len(procs))))
    rec["client_processes"] = len(procs)
    rec["client_kind"] = client_kind
    rec["realtime"] = realtime
    rec["clients_per_process"] = clients_per_process
    rec["relays"] = len(relays)
    rec["relay_cpu_pct"] = float(sum(pct(j) for j in range(1 + len(procs), len(pids))))
    rec["relay_cpu_us_per_frame"] = rec["relay_cpu_pct"] / 100.0 * 1e6 / setting.rate_hz
    rec["sender_late_frames"] = sender.late
    rec["loadavg_1m_before"] = load_before
    rec["not_drained_clients"] = int(sum(int(np.count_nonzero(~r["reached"]))
                                         for r in results))
    rec.update(metrics_delta(before, after))
    sender.late = 0
    return rec


def usable_cpus() -> int:
    """CPUs this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    usable = usable_cpus()
    import numba
    import websockets

    pressure = math.nan
    try:  # share of time some runnable task waited for a CPU, last 60 s (PSI)
        first = Path("/proc/pressure/cpu").read_text().splitlines()[0]
        pressure = float(dict(kv.split("=") for kv in first.split()[1:])["avg60"])
    except (OSError, IndexError, KeyError, ValueError):
        pass
    try:
        autogroup = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        autogroup = False
    return {"cpu": model or platform.processor(), "cpus": os.cpu_count(), "usable_cpus": usable,
            "cpu_pressure_avg60_pct": pressure, "sched_autogroup": autogroup,
            "loadavg": list(os.getloadavg()) if hasattr(os, "getloadavg") else [],
            "python": platform.python_version(), "kernel": platform.release(),
            "numba": numba.__version__, "websockets": websockets.__version__}


def run(quick: bool = False, json_path: str | None = None, *,
        client_counts: Sequence[int] | None = None, duration_s: float | None = None,
        avatars: Sequence[str] = AVATARS, method: str = "egonorm",
        subscribe: Sequence[str] = (), rate_hz: float = RATE_HZ,
        keep_dir: str | None = None, bundle: bool = True, relays: int = 0,
        client_kind: str = "lite", clients_per_process: int = CLIENTS_PER_PROCESS,
        realtime: str = "none", stream: IO[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark; returns (and with ``json_path`` writes) one record per setting.

    Args:
        quick: ~3 s per setting, 1 and 32 clients (CI); else ~10 s and 1, 32, 128 clients.
        json_path: where to write the records (a JSON list).
        client_counts, duration_s: override the settings.
        avatars, method: the avatars of the generated configuration.
        subscribe: streams each client subscribes to (default: all).
        rate_hz: frame rate of the sender.
        keep_dir: keep the configuration, the server's stderr and the clients' raw records
            (``clients-N-K.npz``) in this directory instead of a temporary one.
        bundle: clients ask for ``poses`` bundles (one WebSocket message per frame with
            every stream, as the viewer and the Python client do); False: one message per
            stream.
        relays: with K > 0, also start a local nats-server (``[cluster] nats`` in the
            server's configuration) and K ``egonorm relay`` processes, and measure each
            client count twice: clients on the server, then spread over the relays.
        client_kind: ``lite`` (websockets' sans-I/O protocol in a selector loop, with
            kernel receive stamps) or ``asyncio`` (websockets' asyncio client); see
            :mod:`benchmarks.e2e_client`.
        clients_per_process: connections per client process (at most; at least one process
            per usable CPU).
        realtime: ``none``; ``server``: the server (and relays, nats-server) under
            SCHED_FIFO; ``all``: the client processes and the sender too (a diagnostic, see
            :mod:`benchmarks.e2e_sched`; needs root).
        stream: where the report goes (default stdout).
    """
    import json

    out = stream or sys.stdout
    counts = tuple(client_counts) if client_counts else ((1, 32) if quick else (1, 32, 128))
    dur = duration_s if duration_s is not None else (3.0 if quick else 10.0)
    info = machine()
    print(f"e2e: {info['cpus']} CPUs ({info['usable_cpus']} usable) {info['cpu']}, load "
          f"{' '.join(f'{x:.2f}' for x in info['loadavg'])}, CPU pressure (60 s) "
          f"{info['cpu_pressure_avg60_pct']:.0f} %; python {info['python']}, numba "
          f"{info['numba']}, websockets {info['websockets']}", file=out)
    print("e2e: server, clients and sender share these CPUs (and other jobs may be running): "
          "read the numbers as this machine's, not the design's limit", file=out)
    records: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="egonorm-e2e-") as tmp:
        work = Path(keep_dir or tmp)
        work.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        nats = NatsServer(work) if relays else None
        relay_procs: list[RelayProcess] = []
        server: ServerProcess | None = None
        sender: Sender | None = None
        try:
            if nats is not None:
                nats.start()
            server = ServerProcess(write_config(work, avatars, method,
                                                nats.url if nats else None))
            print(f"e2e: server pid {server.pid} ready in {time.monotonic() - t0:.1f} s "
                  f"(ws {server.ws_url}, udp {server.udp[0]}:{server.udp[1]}); "
                  f"{len(avatars)} avatars ({', '.join(avatars)}, {method}), {rate_hz:g} Hz, "
                  f"{dur:g} s per setting", file=out)
            if nats is not None:
                relay_procs = [RelayProcess(nats.url, work, i) for i in range(relays)]
                print(f"e2e: nats-server pid {nats.pid} ({nats.url}), {relays} relay(s) "
                      f"ready: {', '.join(r.ws_url for r in relay_procs)}", file=out)
            if realtime in ("server", "all"):
                for pid in [server.pid, *(r.pid for r in relay_procs),
                            *([nats.pid] if nats is not None and nats.pid else [])]:
                    set_fifo(pid, PRIORITY["server"])
            if realtime == "all":
                set_fifo_self(PRIORITY["sender"])
            if realtime != "none":
                print(f"e2e: --realtime {realtime}: SCHED_FIFO for the "
                      + ("server" if realtime == "server" else "server, clients and sender")
                      + " (a diagnostic: they run ahead of every other job)", file=out)
            sender = Sender(server.udp)
            for n in counts:
                for via in ([[], relay_procs] if relay_procs else [[]]):
                    rec = measure(server, sender, Setting(n, dur, rate_hz), work, avatars,
                                  subscribe, clients_per_process, bundle=bundle, relays=via,
                                  client_kind=client_kind, realtime=realtime)
                    rec["bundle"] = bundle
                    rec.update({"machine_" + k: v for k, v in info.items()})
                    records.append(rec)
                    where = f"via {len(via)} relay(s)" if via else "direct"
                    print(f"e2e: {n} client(s) {where}: p99 {rec['p99_ms']:.2f} ms, "
                          f"{rec['drops']} drops", file=out, flush=True)
                    time.sleep(0.5)
        finally:
            if realtime == "all":
                normal_self()
            if sender is not None:
                sender.close()
            for r in relay_procs:
                r.stop()
            if server is not None:
                server.stop()
            if nats is not None:
                nats.stop()
    derive(records)
    _report(records, out)
    if json_path:
        Path(json_path).write_text(json.dumps(records, indent=1))
        print(f"wrote {json_path}", file=out)
    return records


def _report(records: list[dict[str, Any]], out: IO[str]) -> None:
    print(table(records, [
        ("clients", "clients", "d"), ("relays", "relays", "d"), ("avatars", "avatars", "d"),
        ("rate_hz", "Hz", ".0f"), ("client_processes", "client procs", "d"),
        ("p50_ms", "p50 ms", ".2f"), ("p99_ms", "p99 ms", ".2f"), ("max_ms", "max ms", ".2f"),
        ("sent", "sent", "d"), ("received_min", "recv min", ".0f"),
        ("received_mean", "recv mean", ".1f"), ("drops", "drops", "d"),
        ("clients_kept_up", "kept up", "d"), ("drops_kept_up", "drops k.u.", "d"),
        ("server_cpu_pct", "server CPU%", ".0f"), ("client_cpu_pct", "client CPU%", ".0f"),
    ]), file=out)
    print("\nwhere the time goes (means, us; from each pose's stamps and the server's "
          "/metrics stage histograms):", file=out)
    print(table(records, [
        ("clients", "clients", "d"),
        ("udp_to_ingest_mean_us", "udp->ingest", ".0f"),
        ("ingest_to_all_retargeted_mean_us", "->retargeted", ".0f"),
        ("ingest_to_send_mean_us", "ingest->send", ".0f"),
        ("send_to_recv_mean_us", "send->recv", ".0f"),
        ("stage_decode_mean_us", "m:decode", ".1f"), ("stage_queue_mean_us", "m:queue", ".0f"),
        ("stage_retarget_mean_us", "m:retarget", ".0f"),
        ("stage_send_mean_us", "m:send", ".0f"), ("stage_total_mean_us", "m:total", ".0f"),
    ]), file=out)
    stamped = [r for r in records if math.isfinite(r.get("kernel_p99_ms", math.nan))]
    if stamped:
        print("\nat the clients' sockets (kernel receive stamps, t_kernel; the latency above "
              "and the goal use the application receive time t_recv; us unless ms):",
              file=out)
        print(table(stamped, [
            ("clients", "clients", "d"), ("relays", "relays", "d"),
            ("kernel_p50_ms", "kernel p50 ms", ".2f"), ("kernel_p99_ms", "kernel p99 ms", ".2f"),
            ("send_to_kernel_p50_us", "send->kernel p50", ".0f"),
            ("send_to_kernel_p99_us", "send->kernel p99", ".0f"),
            ("kernel_to_recv_p50_us", "kernel->recv p50", ".0f"),
            ("kernel_to_recv_p99_us", "kernel->recv p99", ".0f"),
            ("fanout_span_p50_us", "fan-out span p50", ".0f"),
            ("fanout_span_p99_us", "fan-out span p99", ".0f")]), file=out)
    print("\ncontention and drops (server run-queue wait = runnable but waiting for a CPU, "
          "% of wall time):", file=out)
    print(table(records, [
        ("clients", "clients", "d"), ("messages_per_frame", "msgs/frame", "d"),
        ("server_cpu_pct", "server CPU%", ".0f"),
        ("server_cpu_us_per_frame", "srv CPU us/frame", ".0f"),
        ("server_cpu_us_per_client", "srv us/frame/client", ".1f"),
        ("relay_cpu_us_per_frame", "relays us/frame", ".0f"),
        ("server_runqueue_wait_pct", "srv waiting%", ".0f"),
        ("client_cpu_pct", "client CPU%", ".0f"), ("loadavg_1m_before", "load 1m", ".2f"),
        ("udp_kernel_drops", "udp k.drops", "d"),
        ("server_dropped_superseded", "superseded", ".0f"),
        ("server_dropped_client_slow", "client_slow", ".0f"),
        ("udp_to_ingest_p99_us", "udp->ingest p99", ".0f"),
    ]), file=out)
    relayed = [r for r in records if r.get("relays")]
    if relayed:
        print("\nthe NATS hop (t_send -> client receive through NATS and a relay, less the "
              "direct clients' at the same count; ms):", file=out)
        print(table(relayed, [
            ("clients", "clients", "d"), ("relays", "relays", "d"),
            ("send_to_recv_p50_us", "relayed p50 us", ".0f"),
            ("send_to_recv_p99_us", "relayed p99 us", ".0f"),
            ("nats_hop_p50_ms", "hop p50 ms", ".2f"), ("nats_hop_p99_ms", "hop p99 ms", ".2f"),
            ("relay_cpu_pct", "relays CPU%", ".0f"), ("drops", "drops", "d")]), file=out)
    for r in records:
        limit = GOALS.get(r["clients"])
        if limit is None or r.get("relays"):
            continue
        ok = r["p99_ms"] <= limit and r["drops_kept_up"] == 0
        print(f"\ngoal ({r['clients']} clients: p99 <= {limit:g} ms, no drops for clients "
              f"that keep up): {'met' if ok else 'NOT met'} (p99 {r['p99_ms']:.2f} ms, "
              f"{r['drops_kept_up']} drops among {r['clients_kept_up']} clients that kept up, "
              f"{r['drops']} drops in all; to the clients' sockets p99 "
              f"{r.get('kernel_p99_ms', math.nan):.2f} ms)", file=out)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m benchmarks.e2e``: the benchmark with its knobs exposed."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.e2e", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--clients", type=int, nargs="+", help="client counts")
    p.add_argument("--duration", type=float, help="measured seconds per setting")
    p.add_argument("--avatars", nargs="+", default=list(AVATARS))
    p.add_argument("--method", default="egonorm")
    p.add_argument("--subscribe", nargs="+", default=[], help="streams (default: all)")
    p.add_argument("--rate", type=float, default=RATE_HZ)
    p.add_argument("--no-bundle", action="store_true", help="one message per stream")
    p.add_argument("--keep", metavar="DIR", help="keep config, logs and raw records here")
    p.add_argument("--relays", type=int, default=0, metavar="K",
                   help="also measure through a local nats-server and K relays")
    p.add_argument("--client-kind", choices=CLIENT_KINDS, default="lite",
                   help="the client implementation (benchmarks/e2e_client.py)")
    p.add_argument("--clients-per-process", type=int, default=CLIENTS_PER_PROCESS,
                   metavar="N", help="connections per client process (at most)")
    p.add_argument("--realtime", choices=REALTIME_MODES, default="none",
                   help="diagnostic: SCHED_FIFO for the server (and relays), or for all of "
                        "the benchmark's processes (needs root)")
    a = p.parse_args(argv)
    try:
        run(a.quick, a.json, client_counts=a.clients, duration_s=a.duration,
            avatars=a.avatars, method=a.method, subscribe=a.subscribe, rate_hz=a.rate,
            keep_dir=a.keep, bundle=not a.no_bundle, relays=a.relays,
            client_kind=a.client_kind, clients_per_process=a.clients_per_process,
            realtime=a.realtime)
    except RuntimeError as e:  # a process that did not start, or --realtime not permitted
        print(f"python -m benchmarks.e2e: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
