"""The server configuration: one TOML file into frozen, typed, validated dataclasses.

Everything the server reads from its configuration file is decided here; every error is a
:class:`~egonorm_server.errors.ConfigError` naming the file, the key path (``avatars[1].method``)
and what was expected. Unknown keys are errors (a typo must not silently become a default).

Paths (``skeleton``, ``source.file``, ``body``, ``character`` when it names a file,
``outputs[].path``)
are relative to the directory of the configuration file. A value starting with ``package:``
names a file inside an installed Python package instead, located with
:mod:`importlib.resources`: ``package:egonorm_core/data/cmu_143_35_macarena.bvh`` is the demo
clip wherever egonorm is installed.

Security-relevant defaults: bind ``127.0.0.1``; a non-loopback bind needs a token of at least
:data:`MIN_TOKEN_LENGTH` characters (``[server] token`` or the environment variable
``EGONORM_TOKEN``, which wins over the file); browser ``Origin`` headers outside
``allowed_origins`` (plus the server's own address) are refused; on a loopback bind a ``Host``
header that does not name the server is refused (DNS rebinding); message, datagram and line
sizes, WebSocket clients (``max_clients``), positions (``max_position_m``) and the BVH files
read (``max_bvh_*``) are capped; every number is checked for type, finiteness and range.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from egonorm_core.methods import DEFAULT_METHOD, METHODS, MethodSettings

from .config_cluster import ClusterConfig, parse_cluster
from .config_reader import REQUIRED as _REQUIRED
from .config_reader import Reader as _Reader
from .config_server import MIN_TOKEN_LENGTH as MIN_TOKEN_LENGTH
from .config_server import RETARGET_PLACES as RETARGET_PLACES
from .config_server import TOKEN_ENV as TOKEN_ENV
from .config_server import ServerConfig as ServerConfig
from .config_server import check_bind as check_bind
from .config_server import is_loopback as is_loopback
from .config_server import server_section
from .config_settings import method_settings, settings_reader
from .errors import ConfigError
from .paths import project_root

#: Prefix of avatar stream names that carry a performer's own pose.
PERFORMER_PREFIX = "performer:"

UDP_FORMATS: tuple[str, ...] = ("native", "axis-bin", "axis-str", "vmc")
SERIAL_FORMATS: tuple[str, ...] = ("bvhlines", "axis-str", "axis-bin")
VMC_DEFAULT_PORT = 39539
VMC_ORIGINS: tuple[str, ...] = ("calibration", "world")
#: Replay speed factors accepted.
MIN_REPLAY_RATE, MAX_REPLAY_RATE = 0.01, 100.0


def repo_root() -> Path:
    """The project folder with configs/ and clients/ (see :mod:`egonorm_server.paths`)."""
    return project_root()


def default_config_path() -> Path:
    """``configs/default.toml`` of the checkout."""
    return repo_root() / "configs" / "default.toml"


def bundled_skeleton(fmt: str) -> Path | None:
    """The skeleton a wire format implies when a performer names none (Axis Neuron's
    59 joints for ``axis-*``, a Unity humanoid for ``vmc``), else None."""
    d = repo_root() / "configs" / "skeletons"
    if fmt.startswith("axis-"):
        return d / "axis_neuron_59.bvh"
    if fmt == "vmc":
        return d / "vmc_humanoid.bvh"
    return None


@dataclass(frozen=True, slots=True)
class ReplaySourceConfig:
    """``source = {type = "replay", file, rate, loop}``: replay a BVH clip in real time.

    ``rate`` is a speed factor (1.0 = the clip's own frame rate, 2.0 twice as fast),
    :data:`MIN_REPLAY_RATE` to :data:`MAX_REPLAY_RATE`.
    """

    file: Path
    rate: float = 1.0
    loop: bool = True
    type: str = field(default="replay", init=False)


@dataclass(frozen=True, slots=True)
class UdpSourceConfig:
    """``source = {type = "udp", host, port, format}``; ``format`` one of :data:`UDP_FORMATS`."""

    host: str
    port: int
    format: str
    type: str = field(default="udp", init=False)


@dataclass(frozen=True, slots=True)
class SerialSourceConfig:
    """``source = {type = "serial", device, baud, format}``; ``format`` in
    :data:`SERIAL_FORMATS`."""

    device: str
    baud: int = 115200
    format: str = "bvhlines"
    type: str = field(default="serial", init=False)


SourceConfig = ReplaySourceConfig | UdpSourceConfig | SerialSourceConfig


@dataclass(frozen=True, slots=True)
class PerformerConfig:
    """``[[performers]]``.

    Attributes:
        name: unique performer name.
        skeleton: BVH file whose header is the performer's skeleton (default: the replayed
            file for a replay source, the bundled Axis Neuron / Unity humanoid skeleton for
            the ``axis-*`` / ``vmc`` formats; required otherwise).
        calibration_frame: frame of ``skeleton`` holding the calibration pose: an index,
            ``"auto"`` (frame 0 if it is a T-pose, else the OFFSET pose) or ``"rest"``.
        units: units of ``skeleton``: ``"auto"``, ``"m"``, ``"cm"``, ``"mm"``, ``"inch"`` or
            metres per file unit.
        source: where the frames come from.
        body: the performer's fitted body file (``egonorm calibrate-body``), None: the
            body model derived from the skeleton.
    """

    name: str
    skeleton: Path
    calibration_frame: int | str
    units: str | float
    source: SourceConfig
    body: Path | None = None


@dataclass(frozen=True, slots=True)
class AvatarConfig:
    """``[[avatars]]``: ``character`` is a name from ``configs/characters`` or a resolved
    ``.toml``/``.bvh`` path; ``settings`` are the method's settings (``[avatars.settings]``)."""

    name: str
    character: str
    method: str
    performer: str
    settings: MethodSettings = field(default_factory=MethodSettings)


@dataclass(frozen=True, slots=True)
class VmcOutputConfig:
    """``{type = "vmc", avatar, host, port, origin, max_datagram}``: VMC/OSC bundles over
    UDP. ``origin = "calibration"`` (default): the sent Hips position is relative to where
    the avatar's hips stood in the performer's calibration pose (on the floor); ``"world"``:
    the capture volume's origin. ``max_datagram``: bytes per datagram (default 1200)."""

    avatar: str
    host: str = "127.0.0.1"
    port: int = VMC_DEFAULT_PORT
    origin: str = "calibration"
    max_datagram: int = 1200
    type: str = field(default="vmc", init=False)


@dataclass(frozen=True, slots=True)
class BvhOutputConfig:
    """``{type = "bvh", avatar, path}``: record the avatar to a BVH file (see outputs)."""

    avatar: str
    path: Path
    type: str = field(default="bvh", init=False)


OutputConfig = VmcOutputConfig | BvhOutputConfig


@dataclass(frozen=True, slots=True)
class Config:
    """The whole configuration; ``path`` is the file it came from (None: built in code)."""

    server: ServerConfig
    performers: tuple[PerformerConfig, ...]
    avatars: tuple[AvatarConfig, ...]
    outputs: tuple[OutputConfig, ...] = ()
    path: Path | None = None
    cluster: ClusterConfig = ClusterConfig()

    def performer(self, name: str) -> PerformerConfig:
        """The performer called ``name``; the KeyError lists the known ones."""
        for p in self.performers:
            if p.name == name:
                return p
        raise KeyError(f"no performer {name!r}; performers are: "
                       f"{', '.join(p.name for p in self.performers)}")

    def avatars_of(self, performer: str) -> tuple[AvatarConfig, ...]:
        """The avatars bound to ``performer``, in file order."""
        return tuple(a for a in self.avatars if a.performer == performer)

    def with_overrides(self, host: str | None = None, port: int | None = None,
                       token: str | None = None) -> Config:
        """A copy with the bind address / token replaced, checked again for safety."""
        srv = self.server
        srv = dataclasses.replace(srv, host=srv.host if host is None else host,
                                  port=srv.port if port is None else port,
                                  token=srv.token if token is None else token)
        check_bind(srv, str(self.path or "<config>"))
        return dataclasses.replace(self, server=srv)


# ----------------------------------------------------------------------------- helpers

def resolve_path(value: str, base_dir: Path) -> Path:
    """A configured path: ``package:<pkg>/<file>`` inside an installed package, an absolute
    path as is, anything else relative to ``base_dir``."""
    if value.startswith("package:"):
        rest = value[len("package:"):].lstrip("/")
        pkg, _, rel = rest.partition("/")
        if not pkg or not rel:
            raise ValueError(f"expected 'package:<package>/<path>', got {value!r}")
        try:
            root = importlib.resources.files(pkg)
        except ModuleNotFoundError:
            raise ValueError(f"no installed package {pkg!r} (from {value!r})") from None
        return Path(str(root.joinpath(rel)))
    p = Path(value).expanduser()
    return p if p.is_absolute() else (base_dir / p).resolve()


# ----------------------------------------------------------------------------- sections

def _source(r: _Reader, base_dir: Path) -> SourceConfig:
    kind = r.get("type")
    if kind == "replay":
        r = _Reader(r.where, r.table, r.keypath, ("type", "file", "rate", "loop"))
        return ReplaySourceConfig(r.path("file", base_dir, resolve_path),
                                  r.number("rate", 1.0, lo=MIN_REPLAY_RATE, hi=MAX_REPLAY_RATE),
                                  r.boolean("loop", True))
    if kind == "udp":
        r = _Reader(r.where, r.table, r.keypath, ("type", "host", "port", "format"))
        return UdpSourceConfig(r.string("host", "127.0.0.1"), r.integer("port", _REQUIRED, 0,
                                                                        65535),
                               r.string("format", _REQUIRED, UDP_FORMATS))
    if kind == "serial":
        r = _Reader(r.where, r.table, r.keypath, ("type", "device", "baud", "format"))
        return SerialSourceConfig(r.string("device"), r.integer("baud", 115200, 50, 10**8),
                                  r.string("format", "bvhlines", SERIAL_FORMATS))
    raise r.fail("type", "'replay', 'udp' or 'serial'", kind)


def _performer(r: _Reader, base_dir: Path) -> PerformerConfig:
    name = r.string("name")
    if name.startswith(PERFORMER_PREFIX):
        raise r.fail("name", f"a name not starting with {PERFORMER_PREFIX!r}", name)
    src = _source(r.sub("source", ("type", "file", "rate", "loop", "host", "port", "format",
                                   "device", "baud")), base_dir)
    implied = None if isinstance(src, ReplaySourceConfig) else bundled_skeleton(src.format)
    default_skel = src.file if isinstance(src, ReplaySourceConfig) else (implied or _REQUIRED)
    skeleton = r.path("skeleton", base_dir, resolve_path, default_skel)
    cf = r.get("calibration_frame", "auto")
    if isinstance(cf, bool) or not ((isinstance(cf, int) and 0 <= cf < 2**31)
                                    or cf in ("auto", "rest")):
        raise r.fail("calibration_frame", "a frame index in 0..2147483647, 'auto' or 'rest'",
                     cf)
    units = r.get("units", "auto")
    if isinstance(units, bool) or not isinstance(units, str | int | float) or (
            isinstance(units, str) and units not in ("auto", "m", "cm", "mm", "inch")) or (
            not isinstance(units, str) and not (math.isfinite(units) and 1e-6 <= units <= 1e3)):
        raise r.fail("units", "'auto', 'm', 'cm', 'mm', 'inch' or metres per file unit in "
                     "[1e-06, 1000]", units)
    body = r.path("body", base_dir, resolve_path) if "body" in r.table else None
    return PerformerConfig(name, skeleton, cf, units if isinstance(units, str) else float(units),
                           src, body)


def _character_spec(value: str, base_dir: Path) -> str:
    looks_like_path = value.lower().endswith((".toml", ".bvh", ".vrm", ".glb", ".gltf")) or \
        "/" in value or \
        value.startswith("package:")
    return str(resolve_path(value, base_dir)) if looks_like_path else value


def _avatar(r: _Reader, base_dir: Path, performers: list[str]) -> AvatarConfig:
    name = r.string("name")
    if name.startswith(PERFORMER_PREFIX):
        raise r.fail("name", f"a name not starting with {PERFORMER_PREFIX!r}", name)
    character = r.string("character")
    try:
        spec = _character_spec(character, base_dir)
    except ValueError as e:
        raise r.fail("character", f"a character name or file ({e})") from None
    method = r.string("method", DEFAULT_METHOD, METHODS)
    if len(performers) == 1:
        performer = r.string("performer", performers[0])
    else:
        performer = r.string("performer")
    if performer not in performers:
        raise r.fail("performer", f"one of the performers ({', '.join(performers)})", performer)
    raw = r.get("settings", {})
    if not isinstance(raw, dict):
        raise r.fail("settings", "a table of method settings", raw)
    settings = method_settings(settings_reader(r.where, r._key("settings"), raw))
    return AvatarConfig(name, spec, method, performer, settings)


def _output(r: _Reader, base_dir: Path, avatars: list[str]) -> OutputConfig:
    kind = r.get("type")
    if kind == "vmc":
        r = _Reader(r.where, r.table, r.keypath,
                    ("type", "avatar", "host", "port", "origin", "max_datagram"))
        out: OutputConfig = VmcOutputConfig(r.string("avatar"), r.string("host", "127.0.0.1"),
                                            r.integer("port", VMC_DEFAULT_PORT, 1, 65535),
                                            r.string("origin", "calibration", VMC_ORIGINS),
                                            r.integer("max_datagram", 1200, 576, 65507))
    elif kind == "bvh":
        r = _Reader(r.where, r.table, r.keypath, ("type", "avatar", "path"))
        out = BvhOutputConfig(r.string("avatar"), r.path("path", base_dir, resolve_path))
    else:
        raise r.fail("type", "'vmc' or 'bvh'", kind)
    if out.avatar not in avatars:
        raise r.fail("avatar", f"one of the avatars ({', '.join(avatars)})", out.avatar)
    return out


def _unique(where: str, section: str, names: list[str]) -> None:
    seen: set[str] = set()
    for i, n in enumerate(names):
        if n in seen:
            raise ConfigError(f"{where}: {section}[{i}].name: expected a unique name, "
                              f"{n!r} is used twice")
        seen.add(n)


def parse_config(doc: Mapping[str, Any], where: str = "<config>",
                 base_dir: Path | None = None,
                 env: Mapping[str, str] | None = None) -> Config:
    """Validate a parsed TOML document.

    Args:
        doc: the document (``tomllib`` output).
        where: the file name used in error messages.
        base_dir: directory relative paths resolve against (default: the working directory).
        env: environment (default ``os.environ``); only :data:`TOKEN_ENV` is read.

    Raises:
        ConfigError: the message names ``where``, the key path and what was expected.
    """
    base = base_dir if base_dir is not None else Path.cwd()
    top = _Reader(where, doc, "", ("server", "performers", "avatars", "outputs", "cluster"))
    keys = tuple(f.name for f in dataclasses.fields(ServerConfig))
    server = server_section(top.sub("server", keys, {}), base,
                            os.environ if env is None else env, resolve_path)
    check_bind(server, where)
    performers = []
    for i, t in enumerate(top.tables("performers")):
        r = _Reader(where, t, f"performers[{i}]",
                    ("name", "skeleton", "calibration_frame", "units", "source", "body"))
        performers.append(_performer(r, base))
    if not performers:
        raise ConfigError(f"{where}: performers: expected at least one [[performers]] table")
    pnames = [p.name for p in performers]
    _unique(where, "performers", pnames)
    avatars = []
    for i, t in enumerate(top.tables("avatars")):
        r = _Reader(where, t, f"avatars[{i}]",
                    ("name", "character", "method", "performer", "settings"))
        avatars.append(_avatar(r, base, pnames))
    anames = [a.name for a in avatars]
    _unique(where, "avatars", anames)
    outputs = []
    for i, t in enumerate(top.tables("outputs")):
        r = _Reader(where, t, f"outputs[{i}]",
                    ("type", "avatar", "host", "port", "path", "origin", "max_datagram"))
        outputs.append(_output(r, base, anames))
    cluster = parse_cluster(top.sub("cluster", ("nats", "subject_prefix"), {}))
    return Config(server, tuple(performers), tuple(avatars), tuple(outputs), cluster=cluster)


def load_config(path: str | os.PathLike[str], env: Mapping[str, str] | None = None) -> Config:
    """Read and validate the TOML file at ``path`` (relative paths inside resolve against
    its directory). Raises :class:`ConfigError`."""
    p = Path(path).resolve()
    try:
        with p.open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: expected UTF-8 text (TOML), got byte "
                          f"0x{e.object[e.start]:02x} at offset {e.start}") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the configuration: "
                          f"{e.strerror or e}") from None
    cfg = parse_config(doc, str(p), p.parent, env)
    return dataclasses.replace(cfg, path=p)
