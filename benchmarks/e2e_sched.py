"""Real-time scheduling of the end-to-end benchmark's processes (``--realtime``): a
diagnostic, never the default.

On a machine shared with other jobs, the benchmark's processes wait for a CPU: the server
waking up for a datagram or preempted in the middle of a fan-out, a client process behind
another session's job. Under ``SCHED_FIFO`` a process runs as soon as it is runnable, ahead
of every normal process, so a run with ``--realtime server`` measures the server's part as
if it had the CPU whenever it needs one, and ``--realtime all`` approximates a quiet
machine for the whole benchmark (caches and the other jobs' memory traffic are still
shared). Priorities: the sender 30 (the mocap system is another machine in production),
the server, relays and nats-server 20, the client processes 10. Linux only; needs
``CAP_SYS_NICE`` (root). The kernel's real-time throttling (``sched_rt_runtime_us``) keeps
a share of every second for normal processes.
"""

from __future__ import annotations

import os

#: what ``--realtime`` puts under SCHED_FIFO
REALTIME_MODES: tuple[str, ...] = ("none", "server", "all")
#: SCHED_FIFO priority per role
PRIORITY: dict[str, int] = {"sender": 30, "server": 20, "client": 10}


def set_fifo(pid: int, priority: int) -> int:
    """Every thread of process ``pid`` under ``SCHED_FIFO`` at ``priority`` (threads it
    creates later inherit it); returns how many threads were changed.

    Raises:
        RuntimeError: not permitted or not supported here (one line, with the reason).
    """
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError as e:
        raise RuntimeError(f"--realtime: cannot list the threads of process {pid}: "
                           f"{e.strerror}") from None
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except (OSError, AttributeError) as e:
            raise RuntimeError(f"--realtime: SCHED_FIFO for thread {tid} of process {pid} "
                               f"failed ({e}); it needs Linux and CAP_SYS_NICE "
                               "(root)") from None
    return len(tids)


def policy(pid: int) -> str:
    """The scheduling policy of ``pid``'s main thread (``fifo``, ``other``, ...)."""
    names = {getattr(os, n): n[6:].lower() for n in dir(os) if n.startswith("SCHED_")
             and n not in ("SCHED_RESET_ON_FORK",) and isinstance(getattr(os, n), int)}
    try:
        return names.get(os.sched_getscheduler(pid), "?")
    except OSError:
        return "?"


def set_fifo_self(priority: int) -> None:
    """The calling thread (the sender) under ``SCHED_FIFO`` (see :func:`set_fifo`)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as e:
        raise RuntimeError(f"--realtime: SCHED_FIFO for the sender failed ({e}); it needs "
                           "Linux and CAP_SYS_NICE (root)") from None


def normal_self() -> None:
    """The calling thread back under the normal policy (after a ``--realtime all`` run)."""
    if hasattr(os, "SCHED_OTHER"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
