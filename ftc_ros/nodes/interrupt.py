"""Callbacks that a signal may end half-way, without the executor reporting a failure.

rclpy's EventsExecutor logs whatever a callback raises as ``[FATAL] Exception in
'timers' callback`` with the traceback, before it raises it on. Two exceptions are
the normal end of a run, not failures, yet land inside a callback at times:

* SIGTERM's handler (``run_nodes``) raises KeyboardInterrupt wherever the main
  thread is, a callback included;
* on SIGINT rclpy's own handler shuts the context down from its thread, so a
  callback that is publishing or logging then gets an RCLError ("publisher's
  context is invalid"); seen in CI on the plant's start-up log line.

:func:`guard` wraps a callback so that the first is recorded (:func:`requested`; the
spin loop ends and shuts down as for a signal between callbacks) and the second is
dropped once the context is no longer ok. Anything else, and anything raised while
the context is ok, goes to the executor as before.
"""

from __future__ import annotations

import inspect
from typing import Callable

_STATE = {'requested': False, 'terminated': False}
_NO_ARGS = inspect.Signature()
#: the longest a node waits for rclpy's SIGINT shutdown before its clean-up (s)
SIGINT_SHUTDOWN_WAIT_S = 1.0


def requested() -> bool:
    """Whether a guarded callback was interrupted by a KeyboardInterrupt."""
    return _STATE['requested']


def reset() -> None:
    """Forget an earlier interruption (a new run in the same process)."""
    _STATE['requested'] = False


def note_terminate() -> None:
    """A SIGTERM handler of the process ran (``ftc-ros``'s: it then raises KeyboardInterrupt)."""
    _STATE['terminated'] = True


def terminated() -> bool:
    """Whether :func:`note_terminate` was called in this process."""
    return _STATE['terminated']


def signal_ended(context) -> bool:
    """Whether an error raised now is the tail of a signal, not a failure.

    Ctrl-C: rclpy's handler has shut ``context`` down. SIGTERM: the context is still
    ok, but the handler noted it (:func:`note_terminate`); pybind11 turns the
    KeyboardInterrupt the handler raises inside a take into ``RuntimeError: Unable to
    convert call argument``.
    """
    return not context.ok() or _STATE['terminated']


def await_sigint_shutdown(context, timeout_s: float = SIGINT_SHUTDOWN_WAIT_S) -> float:
    """After a KeyboardInterrupt: wait until rclpy's SIGINT handler has shut ``context`` down.

    rclpy's handler raises the KeyboardInterrupt at once but shuts the context down from
    another thread (its deferred signal thread); on a loaded machine the main thread can
    then reach its clean-up (publish, destroy the node, ``rclpy.shutdown``) while
    ``rcl_shutdown`` still runs there, which rcl does not make safe (ros2/rclpy#1352).
    Waits only where that shutdown will come: not after a SIGTERM (this process's own
    handler, :func:`note_terminate`), nor where SIGINT has a handler other than Python's
    default (the bag recorder's own). Returns the seconds waited (at most ``timeout_s``;
    exactly 0.0 where nothing was waited).
    """
    import signal
    import time
    if _STATE['terminated'] or signal.getsignal(signal.SIGINT) is not signal.default_int_handler \
            or not context.ok():
        return 0.0
    t0 = time.monotonic()
    while context.ok() and time.monotonic() - t0 < timeout_s:
        time.sleep(0.001)
    return time.monotonic() - t0


def guard(context, callback: Callable, kind: str = 'timer') -> Callable:
    """``callback`` wrapped for a 'timer', a 'subscription' or a 'service' (``kind``).

    A timer's takes no argument, a subscription's the message, a service's the request
    and the response (an interrupted call answers the response as it is). One wrapper
    serves all three: rclpy calls a service with two arguments, binds a subscription's
    callback to one, and inspects a timer's signature on every call (to pass a
    TimerInfo to callbacks that ask for one; for a bound method that took 70 us a call
    here, a third of an empty timer callback), so the timer wrapper carries a preset
    empty ``__signature__``, which makes that inspection a lookup.
    """
    if kind not in ('timer', 'subscription', 'service'):
        raise ValueError(f"kind must be 'timer', 'subscription' or 'service', got {kind!r}")
    service = kind == 'service'

    def call(*args):
        try:
            return callback(*args)
        except KeyboardInterrupt:
            _STATE['requested'] = True
        except Exception:
            if context.ok():
                raise
        return args[1] if service else None
    if kind == 'timer':
        call.__signature__ = _NO_ARGS
    return call
