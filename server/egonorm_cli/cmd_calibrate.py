"""``egonorm calibrate --performer NAME``: make the performer's current pose its calibration;
with ``--body SECONDS``: record that long and fit the performer's body from the touches.

Sends ``POST /control/calibrate?performer=NAME`` (with ``--body``:
``/control/calibrate-body?performer=NAME&seconds=S``) with ``Authorization: Bearer <token>``
to a running server. The token is ``--token``, else ``$EGONORM_TOKEN``, else the per-run
token file the server wrote beside its configuration (``--config``; loopback servers only).

A live source's calibration is stored beside the server's configuration and used by later
starts (the answer says which file to delete to undo it); a replayed file's is for the
running server only, so one command cannot spoil later demo runs.
"""

from __future__ import annotations

import argparse
import json
import os
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from egonorm_server.calibration import read_token_file, token_path
from egonorm_server.config import TOKEN_ENV, default_config_path
from egonorm_server.errors import UserError

NAME = "calibrate"
HELP = "re-capture a performer's calibration pose on a running server"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options."""
    p.add_argument("--performer", "-p", required=True, help="performer name")
    p.add_argument("--url", default="http://127.0.0.1:8765",
                   help="server base URL (default http://127.0.0.1:8765)")
    p.add_argument("--token", default=None, help=f"access token (default ${TOKEN_ENV} or "
                                                  "the server's token file)")
    p.add_argument("--config", "-c", type=Path, default=default_config_path(),
                   help="the server's configuration, to find its token file")
    p.add_argument("--timeout", type=float, default=30.0,
                   help="seconds to wait (with --body: on top of the recording)")
    p.add_argument("--body", type=float, default=None, metavar="SECONDS",
                   help="record SECONDS of the performer touching their body and fit its "
                        "body model (docs/calibration.md) instead of re-capturing the pose")


def find_token(args: argparse.Namespace) -> str:
    """The token to present (see the module docstring)."""
    token = args.token or os.environ.get(TOKEN_ENV) or read_token_file(
        token_path(Path(args.config).resolve()))
    if not token:
        raise UserError(f"no token: pass --token, set {TOKEN_ENV}, or run on the server's "
                        f"machine with --config pointing at its configuration")
    return token


def run(args: argparse.Namespace) -> int:
    """Send the request; prints the server's answer."""
    token = find_token(args)
    fields: dict[str, str] = {"performer": args.performer}
    route, timeout = "calibrate", args.timeout
    body_s = getattr(args, "body", None)          # callers may build the Namespace by hand
    if body_s is not None:
        if not body_s > 0:
            raise UserError(f"--body: expected a positive number of seconds, got {body_s:g}")
        fields["seconds"] = f"{body_s:g}"
        route, timeout = "calibrate-body", args.timeout + body_s
        print(f"recording performer {args.performer} for {body_s:g} s: touch and hold "
              "(docs/calibration.md)")
    query = urllib.parse.urlencode(fields)
    url = f"{args.url.rstrip('/')}/control/{route}?{query}"
    req = urllib.request.Request(url, data=b"", method="POST",
                                 headers={"Authorization": f"Bearer {token}"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:  # noqa: S310
            body = json.loads(resp.read().decode() or "{}")
    except urllib.error.HTTPError as e:
        text = e.read().decode(errors="replace").strip()
        try:
            text = json.loads(text).get("error", text)
        except ValueError:
            pass
        raise UserError(f"{url}: HTTP {e.code}: {text}") from None
    except (urllib.error.URLError, OSError) as e:
        raise UserError(f"{url}: cannot reach the server ({getattr(e, 'reason', e)})") from None
    if body_s is not None:
        print(f"performer {body.get('performer')}: {body.get('holds')} in "
              f"{body.get('frames')} frames; residuals (mm) {body.get('residuals_mm')}")
        for note in body.get("notes", []):
            print(f"motion: {note}")
        print("fitted body (m): " + ", ".join(f"{k} {v:g}" for k, v in body["body"].items())
              + (f"; saved to {body['saved']}" if body.get("saved") else ""))
        return 0
    who = f"calibrated performer {body.get('performer')} from frame {body.get('seq')}"
    if body.get("saved"):
        print(f"{who}; stored in {body['saved']}: later starts of this config use it "
              f"(to undo: delete that file and restart the server)")
    else:
        print(f"{who} ({body.get('note') or 'for this run only'}; nothing stored: restart "
              "the server to undo)")
    return 0
