"""Real-time scheduling for a loop thread (Linux ``SCHED_FIFO``), opt-in.

On a loaded machine a normal-priority process that wakes for its deadline waits behind
whatever else is runnable; measured here (2 cores, the bundled vehicle and a CPU-bound
benchmark beside a 250 Hz torque loop, 30 s): 28 missed deadlines and a 17 ms worst period
under ``SCHED_OTHER``, none and 5.6 ms under ``SCHED_FIFO`` 10 (``bench/loop_jitter.py``
measures it). This is what flight stacks on Linux do for their control threads (PX4's
POSIX work queues and ros2_control's realtime tools set ``SCHED_FIFO``).

Only the calling thread changes: on Linux ``sched_setscheduler(0, ...)`` is per thread, so
threads started before (the bus worker, Zenoh's runtime) keep normal scheduling, and
:func:`realtime` restores the previous policy on exit. The kernel's RT throttling
(``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) keeps a runaway loop from
freezing the machine.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator

PRIORITY_MAX = 99
AUTO_CONTROLLER_PRIORITY = 20  # what `demo` / `fleet` ask for when allowed
AUTO_VEHICLE_PRIORITY = 10  # below the controller: the vehicle is a stand-in, the loop is measured


class RealtimeError(Exception):
    """Real-time scheduling was asked for and cannot be had (one line for the user)."""


def policy_name() -> str:
    """The calling thread's policy and priority, e.g. ``"SCHED_FIFO 20"`` or ``"SCHED_OTHER"``."""
    if not hasattr(os, "sched_getscheduler"):
        return "unknown"
    pol = os.sched_getscheduler(0)
    if pol == os.SCHED_FIFO:
        return f"SCHED_FIFO {os.sched_getparam(0).sched_priority}"
    if pol == getattr(os, "SCHED_RR", -1):
        return f"SCHED_RR {os.sched_getparam(0).sched_priority}"
    return "SCHED_OTHER"


def _set_fifo(priority: int, what: str) -> None:
    if not isinstance(priority, int) or not 0 <= priority <= PRIORITY_MAX:
        raise RealtimeError(f"{what}: must be an integer 0..{PRIORITY_MAX}, got {priority!r}")
    if not hasattr(os, "sched_setscheduler"):
        raise RealtimeError(f"{what}={priority}: SCHED_FIFO is not available on this OS (Linux only)")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise RealtimeError(
            f"{what}={priority}: SCHED_FIFO not permitted (needs root, CAP_SYS_NICE, or an rtprio "
            f"limit >= {priority} in /etc/security/limits.conf); set it to 0 for normal scheduling") from None
    except OSError as exc:
        raise RealtimeError(f"{what}={priority}: SCHED_FIFO refused: {exc.strerror}") from None


@contextmanager
def realtime(priority: int, what: str = "controller.realtime_priority") -> Iterator[str]:
    """Run the body with the calling thread at ``SCHED_FIFO priority`` (0: unchanged).

    Yields the policy actually in force (:func:`policy_name`). :class:`RealtimeError` if a
    priority > 0 was asked for and is not permitted: a user who asked for real time gets
    it or a clear error, never a silent fallback."""
    if priority == 0:
        yield policy_name()
        return
    before_policy = os.sched_getscheduler(0)
    before_param = os.sched_getparam(0)
    _set_fifo(priority, what)
    try:
        yield policy_name()
    finally:
        os.sched_setscheduler(0, before_policy, before_param)


def require(priority: int, what: str = "controller.realtime_priority") -> None:
    """:class:`RealtimeError` now if :func:`realtime` with ``priority`` would fail later."""
    with realtime(priority, what):
        pass


def permitted(priority: int = AUTO_CONTROLLER_PRIORITY) -> bool:
    """Whether this process may switch a thread to ``SCHED_FIFO priority`` (tried, then undone)."""
    try:
        with realtime(priority):
            return True
    except RealtimeError:
        return False


def set_process_fifo(pid: int, priority: int) -> bool:
    """Every thread of another process (a SITL autopilot the demo started) at SCHED_FIFO
    ``priority``; False where not permitted (nothing changed then)."""
    if not hasattr(os, "sched_setscheduler"):
        return False
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, ValueError):
        return False
    return True
