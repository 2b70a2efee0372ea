"""Ctrl-C and SIGTERM for the command line: raised as exceptions so that every
``finally`` and the atomic writer's clean-up run, but never inside an import.

A ``KeyboardInterrupt`` raised while OpenUSD's script-module loader is importing
``pxr`` from C++ is swallowed there and leaves ``pxr`` half initialised; the
process then fails later with an unrelated ``TypeError``. :func:`held` therefore
records a signal that arrives while the heavy modules load and raises it only when
they are done. This module imports nothing but the standard library.
"""

from __future__ import annotations

import contextlib
import signal
import threading


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C (exit code 143 rather than 130)."""


def _raise_for(signum: int) -> None:
    if signum == signal.SIGTERM:
        raise Terminated()
    raise KeyboardInterrupt()


#: Signals raised by :func:`raising`'s handler, kept until :func:`check` or the
#: block's end: an exception raised inside a ctypes callback (numba loading a
#: kernel from its cache calls back into Python) is printed and dropped there.
_pending: list[int] = []


def _raising_handler(signum, frame):
    _pending.append(signum)
    _raise_for(signum)


def check() -> None:
    """Raise a signal that arrived within :func:`raising` but whose exception was
    swallowed. Cheap; the solver calls it between shots and the bake between stages."""
    if _pending:
        signum = _pending[0]
        _pending.clear()
        _raise_for(signum)


@contextlib.contextmanager
def raising():
    """Within the block SIGINT raises ``KeyboardInterrupt`` and SIGTERM
    :class:`Terminated`, and :func:`check` re-raises one that was swallowed. Outside
    the main thread signals cannot be handled and the block runs unchanged."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _pending.clear()
    previous = {s: signal.signal(s, _raising_handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _pending.clear()


@contextlib.contextmanager
def held():
    """Defer SIGINT and SIGTERM until the block ends, then raise the first one that
    arrived. For imports and other code that must not be cut in the middle."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []

    def record(signum, frame):
        pending.append(signum)

    previous = {s: signal.signal(s, record) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    if pending:
        _raise_for(pending[0])
