"""The WebSocket messages the server sends (msgpack maps) and the one it accepts.

Everything about the wire format towards avatar clients lives here (docs/protocol.md is
its description). Arrays are raw little-endian bytes: ``f32`` float32, ``i32`` int32, to be
read with ``new Float32Array(buf)`` in a browser or ``np.frombuffer(b, "<f4")``.

Server -> client:

- ``hello`` once on connect: ``{type: "hello", protocol: 1, server, clock: "monotonic",
  server_time, avatars: [stream...], performers: [stream...]}``; an avatar stream is
  ``{name, character, method, performer, unit_scale, skeleton, rest, humanoid, body}``,
  a performer stream the same with ``name = "performer:<name>"``, ``performer = <name>``,
  ``character`` the performer's name, ``method = null`` and ``avatars`` (the avatars it
  drives). ``skeleton = {names: [str], parents: [int], offsets: f32 J*3, is_end: [bool]}``
  (metres), ``rest = {rot: f32 J*4 local (w,x,y,z), trans: f32 J*3 local, pos: f32 J*3
  world}``, ``humanoid = {canonical name: joint index}``, ``body = {vertices: f32 V*3 (rest
  pose, world), vert_joint: i32 V, vert_local: f32 V*3 (in the joint's frame), tris: i32
  T*3, tri_region: i32 T, cap_j0, cap_j1: i32 K, cap_radius: f32 K, cap_region: i32 K,
  regions: [str], hand_radius, foot_radius, hand_dir: f32 2x3 (each hand's direction in its
  wrist joint's frame), hand_length: [2] metres, floor, height}``.
- ``pose`` per frame and stream: ``{type: "pose", avatar: stream name, seq, t_capture,
  t_ingest, t_retarget, rot: f32 J*4 local, trans: f32 J*3 local (all joints; the root's is
  its world position), pos: f32 J*3 world, t_send}``; ``t_send`` is when the server fanned
  the frame out (one value per frame, the same for every client and stream). Times are
  seconds: ``t_capture`` on the sender's clock (nil when the wire format has none);
  ``t_ingest``, ``t_retarget`` and ``t_send`` on the server's monotonic clock
  (``time.monotonic()``: arbitrary epoch, only differences mean
  something; ``hello.server_time`` is that clock at connect time).
  The performer's own pose is a ``pose`` with ``avatar = "performer:<name>"``.
- ``poses``: ``{type: "poses", poses: [pose message bytes...]}``, the streams of one frame in
  one message, to clients that asked for bundles.
- ``status`` (relays only): ``{type: "status", stale: bool}`` when the relay loses its feed
  (``stale: true``: no poses until it is back) and when it is back.

Client -> server: only ``{type: "subscribe", avatars: [stream names], bundle: bool,
max_fps: number}`` (which streams to receive, default all, names not served are ignored;
``bundle`` and ``max_fps`` optional). Anything else is counted and ignored.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
from numpy.typing import NDArray

from egonorm_core.body import REGION_NAMES, body_world
from egonorm_core.character import Character
from egonorm_core.humanoid import CANONICAL

from . import __version__
from .pipeline import StreamPose

PROTOCOL_VERSION = 1
#: largest ``max_fps`` a subscribe may ask for (larger values are malformed)
MAX_FPS_LIMIT = 1000.0


def f32(a: NDArray[Any]) -> bytes:
    """Little-endian float32 bytes of an array (C order)."""
    return np.ascontiguousarray(a, dtype="<f4").tobytes()


def i32(a: NDArray[Any]) -> bytes:
    """Little-endian int32 bytes of an array (C order)."""
    return np.ascontiguousarray(a, dtype="<i4").tobytes()


def character_info(ch: Character) -> dict[str, Any]:
    """Skeleton, rest pose, humanoid map and body model of a character (see module doc)."""
    sk, b = ch.skeleton, ch.body
    G, P = ch.rest_world()
    return {
        "skeleton": {"names": list(sk.names), "parents": [int(p) for p in sk.parents],
                     "offsets": f32(sk.offsets), "is_end": [bool(e) for e in sk.is_end]},
        "rest": {"rot": f32(ch.rest_rotations), "trans": f32(ch.rest_translations),
                 "pos": f32(P)},
        "humanoid": {c: int(ch.humanoid.get(c, -1)) for c in CANONICAL
                     if ch.humanoid.get(c, -1) >= 0},
        "body": {"vertices": f32(body_world(b, G, P)), "vert_joint": i32(b.vert_joint),
                 "vert_local": f32(b.vert_local), "tris": i32(b.tris),
                 "tri_region": i32(b.tri_region), "cap_j0": i32(b.cap_j0),
                 "cap_j1": i32(b.cap_j1), "cap_radius": f32(b.cap_radius),
                 "cap_region": i32(b.cap_region), "regions": list(REGION_NAMES),
                 "hand_radius": float(b.hand_radius), "foot_radius": float(b.foot_radius),
                 "hand_dir": f32(b.eff_dir_local[:2]),
                 "hand_length": [float(x) for x in b.eff_length[:2]],
                 "floor": float(b.floor_height), "height": float(b.height)},
        "unit_scale": float(ch.unit_scale),
    }


def avatar_info(name: str, character: Character, method: str, performer: str
                ) -> dict[str, Any]:
    """The hello entry of an avatar stream."""
    return {"name": name, "character": character.name, "method": method,
            "performer": performer, **character_info(character)}


def performer_info(stream: str, name: str, character: Character, avatars: Sequence[str]
                   ) -> dict[str, Any]:
    """The hello entry of a performer stream (``stream`` = ``performer:<name>``)."""
    return {"name": stream, "character": character.name, "method": None, "performer": name,
            "avatars": list(avatars), **character_info(character)}


def encode_hello(avatars: Sequence[Mapping[str, Any]], performers: Sequence[Mapping[str, Any]],
                 server_time: float) -> bytes:
    """The ``hello`` message."""
    data: bytes = msgpack.packb({"type": "hello", "protocol": PROTOCOL_VERSION,
                                 "server": f"egonorm {__version__}", "clock": "monotonic",
                                 "server_time": float(server_time), "avatars": list(avatars),
                                 "performers": list(performers)}, use_bin_type=True)
    return data


def encode_pose_prefix(pose: StreamPose) -> bytes:
    """A ``pose`` message without the value of its last key ``t_send``.

    The map header already counts ``t_send`` and the prefix ends with the packed key, so
    ``prefix + pack_t_send(t)`` is the complete message: the frame is encoded once and only
    the 9-byte send time is written per client.
    """
    body: bytes = msgpack.packb({
        "type": "pose", "avatar": pose.stream, "seq": int(pose.seq),
        "t_capture": None if pose.t_capture is None else float(pose.t_capture),
        "t_ingest": float(pose.t_ingest), "t_retarget": float(pose.t_retarget),
        "rot": f32(pose.rotations), "trans": f32(pose.translations),
        "pos": f32(pose.world_positions)}, use_bin_type=True)
    # 9 entries: a one-byte fixmap header 0x89; count the tenth, t_send, appended below
    assert body[0] == 0x89
    return b"\x8a" + body[1:] + _T_SEND_KEY


_T_SEND = struct.Struct(">Bd")
_T_SEND_KEY = b"\xa6t_send"  # msgpack fixstr of length 6


def pack_t_send(t: float) -> bytes:
    """msgpack float64 of ``t`` (0xcb + 8 bytes big-endian)."""
    return _T_SEND.pack(0xCB, t)


def encode_bundle(messages: list[bytes]) -> bytes:
    """A ``poses`` message carrying several complete ``pose`` messages (msgpack bin each),
    sent instead of one WebSocket message per stream to clients that asked for bundles."""
    out: bytes = msgpack.packb({"type": "poses", "poses": messages}, use_bin_type=True)
    return out


def wants_bundles(data: bytes) -> bool:
    """Whether a (valid) subscribe message sets ``"bundle": true``."""
    try:
        msg = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception:  # same leniency as parse_client_message
        return False
    return isinstance(msg, dict) and msg.get("bundle") is True


def parse_client_message(data: bytes | str) -> tuple[str, list[str] | None]:
    """Classify a client message.

    Returns:
        ``("subscribe", names)`` for a valid subscribe message, ``("ignored", None)`` for a
        well-formed map of another type, ``("junk", None)`` for anything else (text frames,
        bad msgpack, not a map, a subscribe whose ``avatars`` is not a list of strings).
    """
    if isinstance(data, str):
        return "junk", None
    try:
        msg = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception:  # msgpack raises several unrelated types on bad input
        return "junk", None
    if not isinstance(msg, dict) or not isinstance(msg.get("type"), str):
        return "junk", None
    if msg["type"] != "subscribe":
        return "ignored", None
    names = msg.get("avatars")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        return "junk", None
    return "subscribe", names


@dataclass(frozen=True, slots=True)
class Subscribe:
    """A valid ``subscribe`` message.

    Attributes:
        streams: the stream names asked for (unfiltered).
        bundle: several streams per message (``poses``).
        max_fps: at most this many frames per second, or None for every frame.
    """

    streams: tuple[str, ...]
    bundle: bool = False
    max_fps: float | None = None


def parse_subscribe(data: bytes | str) -> tuple[str, Subscribe | None]:
    """Classify a client message as :func:`parse_client_message` does; a valid subscribe
    comes with its fields. ``max_fps`` must be a number in (0, :data:`MAX_FPS_LIMIT`]
    (anything else makes the message ``junk``)."""
    kind, names = parse_client_message(data)
    if kind != "subscribe" or names is None:
        return kind, None
    msg = msgpack.unpackb(data, raw=False, strict_map_key=True)
    fps = msg.get("max_fps")
    if fps is not None:
        if (isinstance(fps, bool) or not isinstance(fps, int | float)
                or not math.isfinite(fps) or not 0 < fps <= MAX_FPS_LIMIT):
            return "junk", None
        fps = float(fps)
    return kind, Subscribe(tuple(names), msg.get("bundle") is True, fps)


def encode_status(stale: bool) -> bytes:
    """A relay's ``status`` message."""
    out: bytes = msgpack.packb({"type": "status", "stale": bool(stale)}, use_bin_type=True)
    return out


def hello_stream_names(data: bytes) -> list[str]:
    """The stream names a ``hello`` message offers (avatars, then performers).

    Raises:
        ValueError: ``data`` is not a hello.
    """
    try:
        msg = msgpack.unpackb(data, raw=False)
    except Exception as e:  # msgpack raises several unrelated types on bad input
        raise ValueError(f"not msgpack: {e}") from None
    if not isinstance(msg, dict) or msg.get("type") != "hello":
        raise ValueError("not a hello message")
    names: list[str] = []
    for key in ("avatars", "performers"):
        for entry in msg.get(key) or []:
            if isinstance(entry, dict) and isinstance(entry.get("name"), str):
                names.append(entry["name"])
    return names
