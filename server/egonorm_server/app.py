"""The live server composed from a :class:`~egonorm_server.config.Config`.

:class:`App` owns everything that runs: sources (ingest adapters), the pipeline and its
performer tasks, the WebSocket/HTTP server, the outputs and the control token. Nothing is
module-level state; two apps can run in one process (the tests do). Start-up order: load
characters and calibrations, build and warm up the retargeters (so no kernel compiles at
the first live frame), open outputs, listen, then start the sources. Shutdown runs the
reverse order and always closes the recordings (their ``Frames:`` count is final).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from websockets.asyncio.server import Server

from egonorm_core.bvh import BvhClip, clip_to_motion, read_bvh
from egonorm_core.character import Character, with_body
from egonorm_core.mesh_body import AvatarCharacter
from egonorm_core.retarget import Retargeter, RetargeterGroup
from egonorm_core.skeleton import Motion

from . import calibration as calib
from .body_calibration import MAX_SECONDS, FrameRecorder, body_file_path, fit_recording
from .body_file import BodyFileError, apply_body_file, write_body_file
from .broadcast import Hub, start_server
from .characters import calibration_pose, load_character, performer_from_clip
from .config import (
    AvatarConfig,
    BvhOutputConfig,
    Config,
    PerformerConfig,
    ReplaySourceConfig,
    SerialSourceConfig,
    UdpSourceConfig,
    VmcOutputConfig,
)
from .errors import ConfigError, os_error_as
from .health import health_of
from .httpd import AvatarFile, HttpRoutes
from .ingest._bounds import FrameBounds
from .ingest.adapters import BvhReplaySource, Decoder, SerialSource, UdpSource
from .ingest.axis import AxisBinaryDecoder, AxisStringDecoder
from .ingest.bvhlines import BvhLinesDecoder
from .ingest.native import NativeDecoder
from .ingest.vmc import VmcDecoder
from .metrics import Metrics
from .nats_link import NatsPublisher
from .outputs import BvhRecorder, VmcSender, calibration_origin
from .pipeline import PerformerRuntime, Pipeline, performer_stream
from .protocol import avatar_info, encode_hello, performer_info
from .source_watch import watch
from .tasks import cancel_and_wait, close_server

log = logging.getLogger("egonorm.app")

Clock = Callable[[], float]
Sleep = Callable[[float], Awaitable[object]]
Source = UdpSource | SerialSource | BvhReplaySource


def url_host(host: str) -> str:
    """The host part of a URL for a bind address (wildcards shown as loopback)."""
    if host in ("0.0.0.0", ""):
        return "127.0.0.1"
    if host == "::":
        return "[::1]"
    return f"[{host}]" if ":" in host else host


def _stale_reader(src: Source) -> Callable[[], float]:
    return lambda: float(src.stale)


class App:
    """A running server.

    Args:
        config: the validated configuration.
        clock: monotonic seconds, shared by sources, pipeline and hub.
        sleep: the replay sources' sleep (tests drive a fake clock with it).
    """

    def __init__(self, config: Config, *, clock: Clock = time.monotonic,
                 sleep: Sleep = asyncio.sleep) -> None:
        self.config = config
        self.clock = clock
        self.sleep = sleep
        self.metrics = Metrics()
        self.hub = Hub(self.metrics, clock, config.server.max_clients)
        self.pipeline: Pipeline | None = None
        self.server: Server | None = None
        self.routes: HttpRoutes | None = None
        self.sources: dict[str, Source] = {}
        self.source_addresses: dict[str, tuple[str, int]] = {}
        self.recorders: list[BvhRecorder] = []
        self.vmc: list[VmcSender] = []
        #: the NATS publisher when ``[cluster] nats`` is set
        self.nats: NatsPublisher | None = None
        self._vmc_origin: list[tuple[str, VmcSender]] = []   # (performer, sender) to re-origin
        self.port = 0
        self.started_at = clock()
        self._base: dict[str, Character] = {}
        self._clips: dict[str, BvhClip] = {}
        self._avatars: dict[str, Character] = {}
        self._calib_pose: dict[str, tuple[Any, Any]] = {}    # raw calibration frame
        self._performers: dict[str, Character] = {}
        self._tasks: list[asyncio.Task[None]] = []
        self._calib_lock = asyncio.Lock()
        self.token_file: Path | None = None
        srv = config.server
        self.control_token = srv.token or calib.new_token()
        self.calibration_file = (calib.calibration_path(config.path)
                                 if config.path is not None else None)

    # ------------------------------------------------------------------ building
    def _key(self, key: str, p: PerformerConfig | None = None) -> str:
        """``"<config file>: <key>"`` (the key ``performers[i].<key>`` for performer ``p``)."""
        i = None if p is None else self.config.performers.index(p)
        return f"{self.config.path or '<config>'}: {key if p is None else f'performers[{i}].{key}'}"

    def _read_bvh(self, path: Path, key: str) -> BvhClip:  # within the configured limits
        with os_error_as(f"{key}: cannot read {path}"):
            return read_bvh(path, self.config.server.bvh_limits)

    def _load_performer(self, p: PerformerConfig) -> Character:
        clip = self._read_bvh(p.skeleton, self._key("skeleton", p))
        self._clips[p.name] = clip
        base = performer_from_clip(clip, p.units, p.calibration_frame, name=p.name)
        if p.body is not None:
            try:
                base = apply_body_file(base, p.body)
            except BodyFileError as e:
                raise ConfigError(f"performer {p.name}: body: {e}") from None
        self._base[p.name] = base
        self._calib_pose[p.name] = calibration_pose(clip, p.units, p.calibration_frame)
        return base

    def _retargeters(self, performer: str, character: Character
                     ) -> list[tuple[str, Retargeter]]:
        # one group per performer: avatars that agree share the performer's encoding, so
        # the retargeters are returned in the group's solve order (encoding leaders first)
        avatars = list(self.config.avatars_of(performer))
        group = RetargeterGroup(character, [(self._avatar(a), a.method, a.settings)
                                            for a in avatars])
        # the optional output filter needs the frame period: the performer's skeleton file's
        clip = self._clips.get(performer)
        if clip is not None:
            for rt in group.retargeters:
                if rt.tables is not None:
                    rt.tables.set_frame_time(clip.frame_time)
        return [(avatars[i].name, group.retargeters[i]) for i in group.solve_order]

    def _avatar(self, a: AvatarConfig) -> Character:
        ch = self._avatars.get(a.name)
        if ch is None:
            ch = self._avatars[a.name] = load_character(a.character)
        return ch

    def _build(self) -> list[PerformerRuntime]:
        stored = (calib.load_calibrations(self.calibration_file)
                  if self.calibration_file is not None else {})
        runtimes = []
        for p in self.config.performers:
            character = self._load_performer(p)
            cal = stored.get(p.name)
            if cal is not None and not self._persists(p.name):
                log.warning("performer %s: the calibration stored in %s is ignored: a "
                            "replayed source is calibrated for one run only (delete the "
                            "file to silence this)", p.name, self.calibration_file)
                cal = None
            if cal is not None:
                try:
                    character = calib.calibrated(character, cal)
                    self._calib_pose[p.name] = (cal.rotations, cal.translations)
                    log.info("performer %s: calibration loaded from %s", p.name,
                             self.calibration_file)
                except ValueError as e:
                    log.warning("performer %s: stored calibration ignored: %s", p.name, e)
            self._performers[p.name] = character
            rt = PerformerRuntime(p.name, character, self._retargeters(p.name, character),
                                  self.clock, self.config.server.stale_after_s)
            runtimes.append(rt)
        return runtimes

    def _hello(self, characters: dict[str, Character], resend: bool = False) -> None:
        avatars = [avatar_info(a.name, self._avatars[a.name], a.method, a.performer)
                   for a in self.config.avatars]
        performers = [performer_info(performer_stream(n), n, ch,
                                     [a.name for a in self.config.avatars_of(n)])
                      for n, ch in characters.items()]
        streams = [a.name for a in self.config.avatars] + [performer_stream(n)
                                                           for n in characters]
        self.hub.set_hello(encode_hello(avatars, performers, self.clock()), streams, resend)

    def _outputs(self) -> None:
        for i, o in enumerate(self.config.outputs):
            a = next(x for x in self.config.avatars if x.name == o.avatar)
            ch = self._avatars[a.name]
            if isinstance(o, BvhOutputConfig):
                clip = self._clips[a.performer]
                with os_error_as(f"{self._key(f'outputs[{i}].path')}: cannot create {o.path}"):
                    self.recorders.append(BvhRecorder(a.name, ch, o.path, clip.frame_time,
                                                      clip.frame_time_text))
            elif isinstance(o, VmcOutputConfig):
                sender = VmcSender(a.name, ch, o.host, o.port, self.metrics, self.clock,
                                   o.max_datagram)
                self.vmc.append(sender)
                if o.origin == "calibration":
                    self._vmc_origin.append((a.performer, sender))
                    sender.set_origin(calibration_origin(self._performers[a.performer], ch,
                                                         *self._calib_pose[a.performer]))

    def _vmc_origins(self, performer: str) -> None:
        """Move the calibration origin of the VMC outputs of ``performer``'s avatars."""
        for p, sender in self._vmc_origin:
            if p == performer:
                sender.set_origin(calibration_origin(self._performers[performer],
                                                     self._avatars[sender.avatar],
                                                     *self._calib_pose[performer]))

    def _avatar_files(self) -> dict[str, AvatarFile]:
        """The model files of the avatars read from VRM/glTF files, for the viewer."""
        return {name: AvatarFile(Path(ch.model_path), ch.model_kind, ch.joint_nodes)
                for name, ch in self._avatars.items()
                if isinstance(ch, AvatarCharacter) and ch.model_path}

    def _decoder(self, p: PerformerConfig, fmt: str, stream: bool) -> Decoder:
        srv = self.config.server
        ch = self._base[p.name]
        sk = ch.skeleton
        if fmt == "native":
            return NativeDecoder({p.name: sk}, max_datagram=srv.max_datagram_bytes,
                                 allow_declare=False)
        if fmt == "axis-bin":
            return AxisBinaryDecoder(sk, order=ch.rotation_orders[0], units=ch.unit_scale,
                                     performer=p.name, stream=stream,
                                     max_datagram=srv.max_datagram_bytes)
        if fmt == "axis-str":
            return AxisStringDecoder(sk, order=ch.rotation_orders[0], units=ch.unit_scale,
                                     performer=p.name, max_frame=srv.max_line_bytes)
        if fmt == "vmc":
            return VmcDecoder(sk, performer=p.name, max_datagram=srv.max_datagram_bytes)
        if fmt == "bvhlines":
            return BvhLinesDecoder(self._clips[p.name], units=p.units, performer=p.name,
                                   max_line=srv.max_line_bytes)
        raise ConfigError(f"performer {p.name}: unknown source format {fmt!r}")

    async def _start_sources(self, pipeline: Pipeline) -> None:
        stale = self.config.server.stale_after_s
        bounds = FrameBounds(self.config.server.max_position_m)
        for p in self.config.performers:
            name = p.name

            def on_frame(frame: Any, name: str = name) -> None:
                pipeline.on_frame(frame.performer or name, frame)

            s = p.source
            src: Source
            if isinstance(s, ReplaySourceConfig):
                motion = self._replay_motion(p, s)
                src = BvhReplaySource(motion, on_frame=on_frame, performer=name, rate=s.rate,
                                      loop=s.loop, clock=self.clock, sleep=self.sleep,
                                      stale_after=stale, bounds=bounds)
                self._tasks.append(asyncio.create_task(src.run(), name=f"replay-{name}"))
            elif isinstance(s, UdpSourceConfig):
                src = UdpSource(self._decoder(p, s.format, False), on_frame=on_frame,
                                host=s.host, port=s.port, clock=self.clock, performer=name,
                                stale_after=stale, name=f"udp:{name}", bounds=bounds)
                with os_error_as(f"{self._key('source', p)}: cannot listen on udp "
                                 f"{s.host}:{s.port}"):
                    self.source_addresses[name] = await src.start()
            elif isinstance(s, SerialSourceConfig):
                src = SerialSource(self._decoder(p, s.format, True), s.device,
                                   on_frame=on_frame, baudrate=s.baud, clock=self.clock,
                                   performer=name, stale_after=stale, bounds=bounds)
                src.start(asyncio.get_running_loop())
            self.sources[name] = src
            self.metrics.source_stale.set_function(_stale_reader(src), name)
        self.metrics.collectors.append(self._collect)
        self._tasks.append(asyncio.create_task(watch(self.sources), name="source-watch"))

    def _replay_motion(self, p: PerformerConfig, s: ReplaySourceConfig) -> Motion:
        clip = (self._clips[p.name] if s.file == p.skeleton
                else self._read_bvh(s.file, self._key("source.file", p)))
        motion, _, _ = clip_to_motion(clip, p.units)
        if motion.skeleton.names != self._base[p.name].skeleton.names:
            raise ConfigError(f"performer {p.name}: the replayed file {s.file} has other "
                              f"joints than the skeleton {p.skeleton}")
        if motion.num_frames == 0:
            raise ConfigError(f"performer {p.name}: the replayed file {s.file} has no frames")
        return motion

    def _collect(self) -> None:
        m = self.metrics
        for name, src in self.sources.items():
            for reason, n in src.stats.decode_errors.items():
                m.decode_errors.set_total(n, name, reason)
        m.uptime.set(self.clock() - self.started_at)

    # ------------------------------------------------------------------ running
    async def start(self) -> None:
        """Build, warm up, listen and start the sources (returns once serving)."""
        srv = self.config.server
        runtimes = await asyncio.to_thread(self._build)
        self.pipeline = Pipeline(runtimes, self.metrics, self.clock)
        await asyncio.to_thread(self.pipeline.warmup, srv.retarget_place)
        self._hello({rt.name: rt.character for rt in runtimes})
        self._outputs()
        self.pipeline.sinks = [self.hub.publish, *self.recorders, *self.vmc]
        self.pipeline.frame_done = [self.hub.flush]
        if self.config.cluster.nats:
            self.nats = NatsPublisher(self.config.cluster.nats,
                                      self.config.cluster.subject_prefix, self.metrics,
                                      lambda: self.hub.hello)
            self.hub.frame_listeners.append(self.nats.offer_frame)
            await self.nats.start()
        loopback_only = srv.token is None
        self.routes = HttpRoutes(web_root=srv.web_root, metrics=self.metrics,
                                 health=self.health, control=self.calibrate,
                                 control_body=self.calibrate_body, host=srv.host,
                                 ws_token=srv.token, control_token=self.control_token,
                                 control_loopback_only=loopback_only,
                                 allowed_origins=srv.allowed_origins,
                                 avatar_files=self._avatar_files(),
                                 allowed_hosts=srv.allowed_hosts,
                                 max_clients=srv.max_clients,
                                 clients=lambda: len(self.hub.clients))
        with os_error_as(f"cannot listen on {srv.host}:{srv.port} (WebSocket and HTTP, "
                         "server.port)"):
            self.server = await start_server(self.hub, srv.host, srv.port,
                                             srv.max_message_bytes, self.routes.process_request)
        # only a listening server writes it (a second one that cannot bind leaves it alone)
        if loopback_only and self.config.path is not None:
            path = calib.token_path(self.config.path)
            if calib.write_token_file(path, self.control_token):
                self.token_file = path
        self.port = int(next(iter(self.server.sockets)).getsockname()[1])
        self.routes.set_port(self.port)
        self.pipeline.start()
        await self._start_sources(self.pipeline)

    @property
    def url(self) -> str:
        """The viewer's URL."""
        return f"http://{url_host(self.config.server.host)}:{self.port}/"

    async def stop(self) -> None:
        """Stop sources, pipeline, outputs and the server, in that order (idempotent)."""
        for src in self.sources.values():
            if isinstance(src, BvhReplaySource):
                src.stop()
            elif isinstance(src, UdpSource):
                src.close()
            else:
                await asyncio.to_thread(src.stop)
        await cancel_and_wait(self._tasks)
        self._tasks.clear()
        self.sources.clear()
        if self.pipeline is not None:
            await self.pipeline.stop()
        if self.nats is not None:
            await self.nats.stop()
            self.nats = None
        for r in self.recorders:
            r.close()
        for v in self.vmc:
            v.close()
        if self.server is not None:
            await close_server(self.server)
            self.server = None
        if self.token_file is not None:
            calib.remove_token_file(self.token_file, self.control_token)
            self.token_file = None

    # ------------------------------------------------------------------ control
    def _recalibrate(self, performer: str, cal: calib.CalibrationFrame
                     ) -> tuple[Character, list[tuple[str, Retargeter]]]:
        character = calib.calibrated(self._base[performer], cal)
        rts = self._retargeters(performer, character)
        for _, rt in rts:
            rt.warmup()
        return character, rts

    def _persists(self, performer: str) -> bool:
        """Whether a live calibration of ``performer`` is stored for later runs: not for a
        replayed file (the demo must not keep whatever frame was playing), else when the
        server has a configuration file."""
        src = self.config.performer(performer).source
        return self.calibration_file is not None and not isinstance(src, ReplaySourceConfig)

    async def calibrate(self, performer: str) -> dict[str, Any]:
        """Make the performer's current frame its calibration pose (from the next frame on)
        and, unless it replays a file, store it beside the configuration (``saved`` in the
        answer: the file, or None with the reason in ``note``).

        Raises:
            KeyError: no such performer. LookupError: no frame received yet.
        """
        assert self.pipeline is not None
        rt = self.pipeline.performers.get(performer)
        if rt is None:
            raise KeyError(f"no performer {performer!r}; performers are: "
                           f"{', '.join(self.pipeline.performers)}")
        async with self._calib_lock:
            frame = rt.last_frame
            if frame is None:
                raise LookupError(f"performer {performer!r} has sent no frame yet")
            cal = calib.CalibrationFrame(rt.character.skeleton.names,
                                         frame.rotations.astype(float).copy(),
                                         frame.translations.astype(float).copy(), rt.last_seq)
            character, rts = await asyncio.to_thread(self._recalibrate, performer, cal)
            rt.replace(character, rts)
            self._performers[performer] = character
            self._calib_pose[performer] = (cal.rotations, cal.translations)
            self._vmc_origins(performer)
            chars = {n: (character if n == performer else r.character)
                     for n, r in self.pipeline.performers.items()}
            self._hello(chars, resend=True)
            if self.nats is not None:
                self.nats.hello_changed()
            saved = self.calibration_file if self._persists(performer) else None
            if saved is not None:
                await asyncio.to_thread(calib.save_calibration, saved, performer, cal)
        log.info("performer %s recalibrated from frame %d", performer, cal.seq)
        note = None
        if saved is None:
            note = ("a replayed source: for this run only" if self.calibration_file is not None
                    else "no configuration file: for this run only")
        return {"performer": performer, "seq": cal.seq,
                "saved": str(saved) if saved is not None else None, "note": note,
                "avatars": [a for a, _ in rts]}

    def _warm(self, performer: str, character: Character) -> list[tuple[str, Retargeter]]:
        rts = self._retargeters(performer, character)
        for _, rt in rts:
            rt.warmup()
        return rts

    async def calibrate_body(self, performer: str, seconds: float) -> dict[str, Any]:
        """Record ``seconds`` of the performer, fit its body model from the touches in them
        (docs/calibration.md) and use it from the next frame on; the body file is saved
        beside the configuration (:func:`~egonorm_server.body_calibration.body_file_path`).

        Raises:
            KeyError: no such performer. LookupError: no frames arrived. ValueError: a bad
            duration, no detectable holds, or an absurd fit (the message says which).
        """
        assert self.pipeline is not None
        rt = self.pipeline.performers.get(performer)
        if rt is None:
            raise KeyError(f"no performer {performer!r}; performers are: "
                           f"{', '.join(self.pipeline.performers)}")
        if not 0.0 < seconds <= MAX_SECONDS:
            raise ValueError(f"seconds: expected a duration in (0, {MAX_SECONDS:g}], "
                             f"got {seconds:g}")
        async with self._calib_lock:
            rec = FrameRecorder(performer_stream(performer))
            self.pipeline.sinks.append(rec)
            try:
                await self.sleep(seconds)
            finally:
                self.pipeline.sinks.remove(rec)
            clip = self._clips.get(performer)
            motion = rec.motion(rt.character, clip.frame_time if clip is not None else 1 / 60)
            live = await asyncio.to_thread(fit_recording, rt.character, motion)
            rts = await asyncio.to_thread(self._warm, performer, live.character)
            rt.replace(live.character, rts)
            self._performers[performer] = live.character
            self._base[performer] = with_body(self._base[performer], live.result.params)
            self._hello({n: (live.character if n == performer else r.character)
                         for n, r in self.pipeline.performers.items()}, resend=True)
            r = live.result
            saved = None
            if self.config.path is not None:
                path = body_file_path(self.config.path, performer)
                holds = [{"hand": h.hand, "place": h.place, "seconds": round(h.duration, 2),
                          "residual_mm": round(float(1000 * g), 2)}
                         for h, g in zip(r.holds, r.residuals, strict=True)]
                await asyncio.to_thread(write_body_file, path, r.params,
                                        live.character.skeleton.names,
                                        f"live recording of {performer}", holds,
                                        f"performer body of {performer}, fitted live; metres")
                saved = str(path)
        log.info("performer %s: body fitted live (%s)", performer, live.summary)
        return {"performer": performer, "frames": motion.num_frames, "holds": live.summary,
                "residuals_mm": [round(float(1000 * g), 2) for g in r.residuals],
                "body": {k: round(v, 6) for k, v in r.values.items()}, "saved": saved,
                "notes": list(r.notes)}

    def health(self) -> dict[str, Any]:
        """The ``/healthz`` body (:func:`egonorm_server.health.health_of`)."""
        return health_of(self)
