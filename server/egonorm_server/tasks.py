"""Small asyncio helpers shared by the app and the pipeline."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Iterable

from websockets.asyncio.server import Server

log = logging.getLogger("egonorm.app")

#: Seconds a closing server gives its clients before aborting their connections.
CLOSE_GRACE_S = 0.4


async def cancel_and_wait(tasks: Iterable[asyncio.Task[None]]) -> None:
    """Cancel ``tasks`` and wait until each has finished (its CancelledError swallowed)."""
    pending = list(tasks)
    for t in pending:
        t.cancel()
    for t in pending:
        try:
            await t
        except asyncio.CancelledError:
            pass


async def close_server(server: Server, grace_s: float = CLOSE_GRACE_S) -> None:
    """Close a websockets server and every connection: a closing handshake for ``grace_s``
    seconds, then the remaining connections (clients that stopped reading, or whose process
    no longer runs its loop) are aborted and their handlers cancelled, so a shutdown never
    waits on a client."""
    server.close()
    try:
        await asyncio.wait_for(asyncio.shield(server.wait_closed()), grace_s)
        return
    except TimeoutError:
        pass
    stuck = list(server.all_connections)
    for conn in stuck:
        conn.transport.abort()
    for task in list(getattr(server, "handler_tasks", ())):
        task.cancel()  # e.g. a request still waiting for a body-calibration recording
    log.info("aborted %d connection(s) that did not close in %.1f s", len(stuck), grace_s)
    try:
        await asyncio.wait_for(server.wait_closed(), grace_s)
    except TimeoutError:
        log.warning("server connections still open after the shutdown grace period")
