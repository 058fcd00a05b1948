"""Counters, gauges and histograms rendered in the Prometheus text exposition format (0.0.4).

No dependency and no global registry: the app owns one :class:`Metrics` and hands it to the
parts that count. Updating a metric is a dict update (cheap enough for every frame); rendering
happens only when ``/metrics`` is scraped. Gauges may be callbacks evaluated at render time
(e.g. whether a source is stale right now).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Iterable

Labels = tuple[str, ...]

#: Default histogram buckets for per-stage latencies, seconds (10 us .. 1 s).
STAGE_BUCKETS: tuple[float, ...] = (
    1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1,
    0.25, 0.5, 1.0)


def _escape(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def _fmt(x: float) -> str:
    if math.isinf(x):
        return "+Inf" if x > 0 else "-Inf"
    if math.isnan(x):
        return "NaN"
    if float(x).is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(float(x))


def _labels(names: Labels, values: Labels, extra: str = "") -> str:
    parts = [f'{n}="{_escape(v)}"' for n, v in zip(names, values, strict=True)]
    if extra:
        parts.append(extra)
    return "{" + ",".join(parts) + "}" if parts else ""


class _Metric:
    kind = "untyped"

    def __init__(self, name: str, help_text: str, labelnames: Labels) -> None:
        self.name, self.help, self.labelnames = name, help_text, labelnames

    def _check(self, labels: Labels) -> None:
        if len(labels) != len(self.labelnames):
            raise ValueError(f"metric {self.name} takes labels {self.labelnames}, got {labels}")

    def header(self) -> list[str]:
        return [f"# HELP {self.name} {self.help}", f"# TYPE {self.name} {self.kind}"]

    def samples(self) -> Iterable[str]:  # pragma: no cover - overridden
        return ()


class Counter(_Metric):
    """A monotonically increasing count per label set."""

    kind = "counter"

    def __init__(self, name: str, help_text: str, labelnames: Labels = ()) -> None:
        super().__init__(name, help_text, labelnames)
        self.values: dict[Labels, float] = {}

    def inc(self, *labels: str, amount: float = 1.0) -> None:
        """Add ``amount`` (>= 0) to the series with these label values."""
        key = tuple(labels)
        if key not in self.values:
            self._check(key)
            self.values[key] = 0.0
        self.values[key] += amount

    def set_total(self, value: float, *labels: str) -> None:
        """Set the series to an absolute total kept elsewhere (e.g. a decoder's stats)."""
        key = tuple(labels)
        self._check(key)
        self.values[key] = float(value)

    def get(self, *labels: str) -> float:
        """Current value (0 for a series never incremented)."""
        return self.values.get(tuple(labels), 0.0)

    def samples(self) -> Iterable[str]:
        if not self.values and not self.labelnames:
            yield f"{self.name} 0"
        for key, v in sorted(self.values.items()):
            yield f"{self.name}{_labels(self.labelnames, key)} {_fmt(v)}"


class Gauge(_Metric):
    """A value that goes up and down, set directly or read from a callback at render time."""

    kind = "gauge"

    def __init__(self, name: str, help_text: str, labelnames: Labels = ()) -> None:
        super().__init__(name, help_text, labelnames)
        self.values: dict[Labels, float] = {}
        self.callbacks: dict[Labels, Callable[[], float]] = {}

    def set(self, value: float, *labels: str) -> None:
        """Set the series with these label values."""
        key = tuple(labels)
        self._check(key)
        self.values[key] = float(value)

    def set_function(self, fn: Callable[[], float], *labels: str) -> None:
        """Evaluate ``fn()`` for this series at every render."""
        key = tuple(labels)
        self._check(key)
        self.callbacks[key] = fn

    def get(self, *labels: str) -> float:
        """Current value (callback evaluated now)."""
        key = tuple(labels)
        if key in self.callbacks:
            return float(self.callbacks[key]())
        return self.values.get(key, 0.0)

    def samples(self) -> Iterable[str]:
        keys = sorted(set(self.values) | set(self.callbacks))
        if not keys and not self.labelnames:
            yield f"{self.name} 0"
        for key in keys:
            yield f"{self.name}{_labels(self.labelnames, key)} {_fmt(self.get(*key))}"


class Histogram(_Metric):
    """Cumulative-bucket histogram per label set (``_bucket``, ``_sum``, ``_count``)."""

    kind = "histogram"

    def __init__(self, name: str, help_text: str, labelnames: Labels = (),
                 buckets: tuple[float, ...] = STAGE_BUCKETS) -> None:
        super().__init__(name, help_text, labelnames)
        self.bounds = tuple(sorted(buckets))
        self.series: dict[Labels, list[float]] = {}  # per-bucket counts + [sum, count]

    def observe(self, value: float, *labels: str) -> None:
        """Record one observation (seconds for the stage histograms)."""
        key = tuple(labels)
        s = self.series.get(key)
        if s is None:
            self._check(key)
            s = self.series[key] = [0.0] * (len(self.bounds) + 2)
        i = bisect.bisect_left(self.bounds, value)
        if i < len(self.bounds):
            s[i] += 1
        s[-2] += value
        s[-1] += 1

    def count(self, *labels: str) -> int:
        """Number of observations of a series."""
        s = self.series.get(tuple(labels))
        return int(s[-1]) if s else 0

    def samples(self) -> Iterable[str]:
        for key, s in sorted(self.series.items()):
            cum = 0.0
            for b, n in zip(self.bounds, s, strict=False):
                cum += n
                le = _labels(self.labelnames, key, f'le="{_fmt(b)}"')
                yield f"{self.name}_bucket{le} {_fmt(cum)}"
            le = _labels(self.labelnames, key, 'le="+Inf"')
            yield f"{self.name}_bucket{le} {_fmt(s[-1])}"
            yield f"{self.name}_sum{_labels(self.labelnames, key)} {_fmt(s[-2])}"
            yield f"{self.name}_count{_labels(self.labelnames, key)} {_fmt(s[-1])}"


class Metrics:
    """The server's metrics (names are the public interface documented in operations).

    Attributes:
        frames_in: ``egonorm_frames_in_total{source}`` frames accepted into a slot.
        frames_out: ``egonorm_frames_out_total{avatar}`` poses published (avatars and
            ``performer:<name>`` streams).
        frames_dropped: ``egonorm_frames_dropped_total{reason}``; reasons: ``old_seq`` (older
            or duplicate sequence number), ``superseded`` (a newer frame replaced an unread
            one), ``client_slow`` (a client's slot was overwritten before it was sent),
            ``unknown_performer``, and whatever the ingest adapters report.
        decode_errors: ``egonorm_decode_errors_total{source,reason}`` (from ingest stats).
        source_stale: ``egonorm_source_stale{source}`` 1 when no frame arrived for
            ``stale_after_s``.
        clients: ``egonorm_clients`` connected WebSocket clients.
        refused: ``egonorm_http_refused_total{reason}`` requests and WebSocket handshakes
            refused: ``max_clients``, ``host`` (Host header not a name of this server),
            ``origin``, ``token``, ``path``, ``metrics_token``, ``avatar_token``,
            ``control_peer``, ``control_token``.
        client_messages: ``egonorm_client_messages_total{kind}`` messages received from
            clients: ``subscribe``, ``ignored`` (another type), ``junk`` (not a msgpack map).
        stage: ``egonorm_stage_seconds{stage}``: ``decode`` (datagram received -> frame in
            the slot), ``queue`` (waiting in the slot), ``retarget`` (all avatars of one
            frame), ``send`` (pose published -> written to one client), ``total`` (datagram
            received -> written to one client).
    """

    def __init__(self) -> None:
        self.frames_in = Counter("egonorm_frames_in_total", "Frames accepted per source.",
                                 ("source",))
        self.frames_out = Counter("egonorm_frames_out_total", "Poses published per avatar.",
                                  ("avatar",))
        self.frames_dropped = Counter("egonorm_frames_dropped_total",
                                      "Frames or poses dropped, by reason.", ("reason",))
        self.decode_errors = Counter("egonorm_decode_errors_total",
                                     "Undecodable input per source and reason.",
                                     ("source", "reason"))
        self.source_stale = Gauge("egonorm_source_stale",
                                  "1 when the source sent nothing for stale_after_s.",
                                  ("source",))
        self.clients = Gauge("egonorm_clients", "Connected WebSocket clients.")
        self.refused = Counter("egonorm_http_refused_total",
                               "HTTP requests and WebSocket handshakes refused, by reason.",
                               ("reason",))
        self.client_messages = Counter("egonorm_client_messages_total",
                                       "Messages received from clients, by kind.", ("kind",))
        self.stage = Histogram("egonorm_stage_seconds", "Latency per pipeline stage.",
                               ("stage",))
        self.uptime = Gauge("egonorm_uptime_seconds", "Seconds since the server started.")
        #: called before every render (e.g. to copy the ingest adapters' counters)
        self.collectors: list[Callable[[], None]] = []
        self._all: list[_Metric] = [self.frames_in, self.frames_out, self.frames_dropped,
                                    self.decode_errors, self.source_stale, self.clients,
                                    self.refused,
                                    self.client_messages, self.stage, self.uptime]

    def render(self) -> str:
        """The exposition text (``Content-Type: text/plain; version=0.0.4``)."""
        for collect in self.collectors:
            collect()
        lines: list[str] = []
        for m in self._all:
            lines += m.header()
            lines += list(m.samples())
        return "\n".join(lines) + "\n"
