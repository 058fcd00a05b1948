"""The ``/healthz`` body of the live server (JSON-able dict)."""

from __future__ import annotations

from typing import Any

from .config import is_loopback


def health_of(app: Any) -> dict[str, Any]:
    """The ``/healthz`` body of a running :class:`egonorm_server.app.App`: status, uptime,
    sources (type, stale, frames, decode errors, last frame age [s]), performers (where
    each steps, step cost [us], avatars, last sequence number), clients, recordings,
    whether the bind is loopback, and NATS."""
    sources: dict[str, Any] = {}
    for name, src in app.sources.items():
        last = src.last_frame_time
        sources[name] = {"type": app.config.performer(name).source.type,
                         "stale": bool(src.stale), "frames": src.stats.frames,
                         "decode_errors": src.stats.errors_total,
                         "last_frame_age_s": None if last is None else app.clock() - last}
    perf = {} if app.pipeline is None else {
        n: {"place": r.place, "step_us": round(r.step_cost_s * 1e6, 1),
            "avatars": [a for a, _ in r.retargeters], "seq": r.last_seq}
        for n, r in app.pipeline.performers.items()}
    return {"status": "ok", "uptime_s": app.clock() - app.started_at,
            "sources": sources, "performers": perf, "clients": app.hub.snapshot(),
            "recordings": [{"avatar": r.avatar, "path": str(r.path), "frames": r.frames}
                           for r in app.recorders],
            "loopback": is_loopback(app.config.server.host),
            "nats": None if app.nats is None else app.nats.health()}
