"""``egonorm calibrate --performer NAME``: make the performer's current pose its calibration.

Sends ``POST /control/calibrate?performer=NAME`` with ``Authorization: Bearer <token>`` to a
running server. The token is ``--token``, else ``$EGONORM_TOKEN``, else the per-run token
file the server wrote beside its configuration (``--config``; loopback servers only).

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
    p.add_argument("--timeout", type=float, default=30.0, help="seconds to wait")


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
    query = urllib.parse.urlencode({"performer": args.performer})
    url = f"{args.url.rstrip('/')}/control/calibrate?{query}"
    req = urllib.request.Request(url, data=b"", method="POST",
                                 headers={"Authorization": f"Bearer {token}"})
    try:
        with urllib.request.urlopen(req, timeout=args.timeout) as resp:  # noqa: S310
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
    who = f"calibrated performer {body.get('performer')} from frame {body.get('seq')}"
    if body.get("saved"):
        print(f"{who}; stored in {body['saved']}: later starts of this config use it "
              f"(to undo: delete that file and restart the server)")
    else:
        print(f"{who} ({body.get('note') or 'for this run only'}; nothing stored: restart "
              "the server to undo)")
    return 0
