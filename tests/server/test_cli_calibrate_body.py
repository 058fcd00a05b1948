"""``egonorm calibrate-body`` end to end on takes built from a known body, and the body file
used by ``egonorm retarget --performer-body`` and by a performer's ``body`` in the server
configuration."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from egonorm_cli.cli import main
from egonorm_server import calibration as calib
from egonorm_server.app import App
from egonorm_server.body_file import (
    BodyFileError,
    apply_body_file,
    format_body_file,
    read_body_file,
)
from egonorm_server.characters import performer_from_clip
from egonorm_server.config import parse_config
from egonorm_server.errors import ConfigError

from egonorm_core.body import BodyParams
from egonorm_core.bvh import clip_to_motion, motion_to_clip, read_bvh, write_bvh
from egonorm_core.retarget import Retargeter, world_positions

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))
from calib_take import KNOWN, PINS, TakeBuilder, build_take, known_performer  # noqa: E402


def _write_take(path: Path, touches: tuple[tuple[str, str], ...] | None = None) -> Path:
    motion, _ = build_take(touches) if touches is not None else build_take()
    path.write_text(write_bvh(motion_to_clip(motion, scale=0.01)), encoding="utf-8")  # cm
    return path


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, str]:
    d = tmp_path_factory.mktemp("calib")
    take = _write_take(d / "take.bvh")
    body = d / "BODY.toml"
    import contextlib
    import io
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(["calibrate-body", str(take), "-o", str(body), "--units", "cm", "-q"])
    assert status == 0
    return take, body, out.getvalue()


def test_prints_holds_fit_and_residuals(calibrated: tuple[Path, Path, str]) -> None:
    _, _, text = calibrated
    assert ("found 13 holds: head top (right hand, 1.0 s), face (right hand, 1.0 s), "
            "back of the head (left hand, 1.0 s), chest (right hand, 1.0 s)") in text
    assert "left forearm (right hand, 1.0 s)" in text
    for key in set(PINS.values()):
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(key + " "))
        assert f"{100 * getattr(KNOWN, key):.1f}" in line and line.endswith("*"), line
    res = next(ln for ln in text.splitlines() if ln.startswith("residual per hold (mm):"))
    values = [float(x.split()[-1]) for x in res.split(": ", 1)[1].split("; ")]
    assert len(values) == 13 and max(abs(v) for v in values) < 5.0
    assert "warning" not in text and "wrote" in text


def test_body_file_has_the_params_and_the_joints(calibrated: tuple[Path, Path, str]) -> None:
    take, body, _ = calibrated
    bf = read_body_file(body)
    assert bf.joints == read_bvh(take).names and bf.source == "take.bvh"
    for key in set(PINS.values()):
        assert getattr(bf.params, key) == pytest.approx(getattr(KNOWN, key), abs=0.002)
    # written, read and written again: the same text
    assert format_body_file(bf.params, bf.joints, bf.source) in body.read_text()


def test_retarget_uses_the_performer_body(tmp_path: Path,
                                          calibrated: tuple[Path, Path, str]) -> None:
    _, body, _ = calibrated
    short = _write_take(tmp_path / "short.bvh", (("right", "chest"),))
    out = tmp_path / "out.bvh"
    assert main(["retarget", str(short), "--units", "cm", "-t", "ogre", "-o", str(out),
                 "--performer-body", str(body), "-q"]) == 0
    clip = read_bvh(short)
    motion, _, _ = clip_to_motion(clip, "cm")
    plain = performer_from_clip(clip, "cm", None, name="short")
    fitted = apply_body_file(plain, body)
    assert fitted.body.params.chest_front == pytest.approx(read_body_file(body).params
                                                           .chest_front)
    from egonorm_server.characters import load_character
    ogre = load_character("ogre")
    got, _, _ = clip_to_motion(read_bvh(out), "m")
    want = world_positions(Retargeter(fitted, ogre, "egonorm").run(motion))
    other = world_positions(Retargeter(plain, ogre, "egonorm").run(motion))
    assert np.abs(world_positions(got) - want).max() < 1e-6
    assert np.abs(other - want).max() > 1e-4      # the body file made a difference


def test_a_body_of_another_skeleton_is_refused(tmp_path: Path, capsys,
                                               calibrated: tuple[Path, Path, str]) -> None:
    take, body, _ = calibrated
    bad = tmp_path / "other.toml"
    bad.write_text(body.read_text().replace('"head_end"', '"tail"'), encoding="utf-8")
    assert main(["retarget", str(take), "--units", "cm", "-t", "ogre", "-o",
                 str(tmp_path / "x.bvh"), "--performer-body", str(bad), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "'tail'" in err and str(bad) in err
    assert not (tmp_path / "x.bvh").exists()


def test_no_holds_says_what_it_looked_for(tmp_path: Path, capsys) -> None:
    b = TakeBuilder(known_performer(), seed=2)
    b.hold(b.neutral, 0.5)
    b.move(b.posture(30.0), 1.0)
    b.move(b.neutral, 1.0)
    take = tmp_path / "idle.bvh"
    take.write_text(write_bvh(motion_to_clip(b.motion())), encoding="utf-8")
    body = tmp_path / "BODY.toml"
    assert main(["calibrate-body", str(take), "-o", str(body), "--units", "m", "-q"]) == 2
    cap = capsys.readouterr()
    assert "found 0 holds" in cap.out
    assert "looked for a hand" in cap.out and "0.5 s" in cap.out and "lower back" in cap.out
    assert "no detectable holds" in cap.err and "--motion-only" in cap.err
    assert not body.exists()
    assert main(["calibrate-body", str(take), "-o", str(body), "--units", "m", "-q",
                 "--motion-only"]) == 0
    assert "motion-only fit" in capsys.readouterr().out
    assert read_body_file(body).params.upper_leg_radius is not None


def test_bad_options_are_one_line_errors(tmp_path: Path, capsys,
                                         calibrated: tuple[Path, Path, str]) -> None:
    take, _, _ = calibrated
    out = tmp_path / "b.toml"
    assert main(["calibrate-body", str(take), "-o", str(out), "--units", "furlong"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "take.bvh" in err and "'furlong'" in err
    assert main(["calibrate-body", str(take), "-o", str(tmp_path / "no" / "b.toml")]) == 2
    cap = capsys.readouterr()
    assert "does not exist" in cap.err and cap.out == ""          # refused before fitting
    assert not out.exists()


def test_bad_body_files_name_the_problem(tmp_path: Path) -> None:
    p = tmp_path / "b.toml"
    p.write_text("[body]\nchest_front = 0.1\n", encoding="utf-8")
    with pytest.raises(BodyFileError, match="skeleton.joints"):
        read_body_file(p)
    p.write_text('[skeleton]\njoints = ["a"]\n[body]\nchest_frnt = 0.1\n', encoding="utf-8")
    with pytest.raises(BodyFileError, match="'chest_frnt'"):
        read_body_file(p)
    p.write_text('[skeleton]\njoints = ["a"]\n[body]\nchest_front = -0.1\n', encoding="utf-8")
    with pytest.raises(BodyFileError, match="chest_front.*positive"):
        read_body_file(p)
    with pytest.raises(BodyFileError, match="no such body file"):
        read_body_file(tmp_path / "absent.toml")


def test_server_performer_body(tmp_path: Path, calibrated: tuple[Path, Path, str]) -> None:
    take, body, _ = calibrated
    doc = {"performers": [{"name": "p", "skeleton": "take.bvh", "units": "cm",
                           "body": "BODY.toml",
                           "source": {"type": "udp", "port": 0, "format": "native"}}],
           "avatars": [{"name": "a", "character": "child"}]}
    cfg = parse_config(doc, "x.toml", take.parent, env={})
    assert cfg.performers[0].body == body.resolve()
    app = App(cfg)
    ch = app._load_performer(cfg.performers[0])
    want = read_body_file(body).params
    assert ch.body.params.waist_front == pytest.approx(want.waist_front)
    # a live recalibration keeps the fitted body
    G0 = ch.rest_rotations
    cal = calib.CalibrationFrame(ch.skeleton.names, G0.copy(), ch.rest_translations.copy())
    again = calib.calibrated(ch, cal)
    assert again.body.params.waist_front == pytest.approx(want.waist_front)
    # and a body file of another skeleton is refused naming the joint
    bad = tmp_path / "bad.toml"
    bad.write_text(body.read_text().replace('"head_end", ', ""), encoding="utf-8")
    doc["performers"][0]["body"] = str(bad)
    cfg = parse_config(doc, "x.toml", take.parent, env={})
    with pytest.raises(ConfigError, match="performer p: body: .*'head_end'"):
        App(cfg)._load_performer(cfg.performers[0])


def test_serve_check_reports_a_mismatching_body(tmp_path: Path,
                                                calibrated: tuple[Path, Path, str]) -> None:
    from egonorm_server.config_check import check_config
    take, body, _ = calibrated
    bad = tmp_path / "bad.toml"
    bad.write_text(body.read_text().replace('"head_end", ', ""), encoding="utf-8")
    results = []
    for b in (body, bad):
        doc = {"performers": [{"name": "p", "skeleton": str(take), "units": "cm",
                               "body": str(b),
                               "source": {"type": "udp", "port": 0, "format": "native"}}],
               "avatars": [{"name": "a", "character": "child"}]}
        results.append(check_config(parse_config(doc, "x.toml", tmp_path, env={}),
                                    bind=lambda *a: None).problems)
    assert not any(pr.startswith("performers[0].body") for pr in results[0])
    (line,) = [pr for pr in results[1] if pr.startswith("performers[0].body")]
    assert "'head_end'" in line and "\n" not in line


def test_server_body_key_is_validated(tmp_path: Path) -> None:
    doc = {"performers": [{"name": "p", "skeleton": "x.bvh", "body": 3,
                           "source": {"type": "udp", "port": 0, "format": "native"}}],
           "avatars": [{"name": "a", "character": "child"}]}
    with pytest.raises(ConfigError, match=r"performers\[0\]\.body: expected a non-empty"):
        parse_config(doc, "x.toml", tmp_path, env={})


def test_body_params_from_the_file_build_a_performer(calibrated: tuple[Path, Path, str]
                                                     ) -> None:
    _, body, _ = calibrated
    params = read_body_file(body).params
    assert isinstance(params, BodyParams)
    ch = known_performer(params)
    assert ch.body.params.head_radius == pytest.approx(params.head_radius)


def test_live_endpoint_records_and_fits_the_body(tmp_path: Path, capsys) -> None:
    """A replayed calibration take (real sockets on 127.0.0.1): ``egonorm calibrate --body``
    asks the endpoint to record it; the server finds the touches, fits the body and uses it,
    and saves the body file beside the config. A recording too short to hold a touch
    answers 409 saying what was looked for."""
    import asyncio
    import dataclasses
    import json

    from live_helpers import http

    b = TakeBuilder(known_performer(), seed=4)
    b.hold(b.neutral, 1.5, noise_deg=0.3)
    b.touch("right", "chest", seconds=2.0)
    b.touch("left", "belly", seconds=2.0)
    take = tmp_path / "take.bvh"
    take.write_text(write_bvh(motion_to_clip(b.motion())), encoding="utf-8")
    duration = b.motion().num_frames * b.motion().frame_time       # 8.5 s, replayed 2x
    doc = {"server": {"port": 0},
           "performers": [{"name": "p", "units": "m",
                           "source": {"type": "replay", "file": "take.bvh", "rate": 2.0,
                                      "loop": True}}],
           "avatars": [{"name": "a", "character": "child", "method": "copy"}]}
    cfg = parse_config(doc, str(tmp_path / "live.toml"), tmp_path, env={})
    cfg = dataclasses.replace(cfg, path=tmp_path / "live.toml")

    async def inner() -> tuple[int, int, dict, float]:
        app = App(cfg)
        await app.start()
        try:
            auth = {"Authorization": f"Bearer {app.control_token}"}
            seconds = duration / 2.0 - 0.3          # one loop, from its lead-in on
            status = await asyncio.to_thread(main, [
                "calibrate", "--performer", "p", "--url", f"http://127.0.0.1:{app.port}",
                "--token", app.control_token, "--body", f"{seconds:g}"])
            assert app.pipeline is not None
            await asyncio.sleep(0.2)                # the next frames use the new body
            chest = app.pipeline.performers["p"].character.body.params.chest_front
            again = await http(app.port, "POST",
                               "/control/calibrate-body?performer=p&seconds=0.3", auth)
            bad = await http(app.port, "POST", "/control/calibrate-body?performer=p", auth)
            assert bad.status == 400
        finally:
            await app.stop()
        return status, again.status, json.loads(again.body), float(chest or 0.0)

    status, status2, body2, chest = asyncio.run(asyncio.wait_for(inner(), 60))
    out = capsys.readouterr().out
    assert status == 0, out
    assert ("performer p: found 2 holds: chest (right hand, 1.0 s), belly (left hand, "
            "1.0 s)") in out
    residuals = out.split("residuals (mm) [", 1)[1].split("]", 1)[0].split(", ")
    assert max(abs(float(x)) for x in residuals) < 5.0
    assert chest == pytest.approx(KNOWN.chest_front, abs=0.003)
    path = Path(out.split("saved to ", 1)[1].split()[0])
    saved = read_body_file(path)
    assert path.parent == tmp_path and path.name == "live.toml.p.body.toml"
    assert saved.params.waist_front == pytest.approx(KNOWN.waist_front, abs=0.003)
    assert status2 == 409 and "no detectable holds" in body2["error"]
    assert "looked for a hand still" in body2["error"]
