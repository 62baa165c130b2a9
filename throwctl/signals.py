"""SIGTERM and SIGHUP (a closed SSH terminal) unwind like Ctrl-C: the loop stops the arm and the session closes
its recording. Unlike Ctrl-C they also end the operator's console, which takes Ctrl-C as "stop this motion",
then goes on with the next command: a terminated process must not.

One signal unwinds; more while it does are ignored, so a second SIGTERM cannot break into the arm's stop.

Why a helper thread: Python runs a handler only when the main thread gets back to the interpreter. Blocked at
the console's prompt in readline, it does so only when its `select` is interrupted; a signal that came just
before that `select` began interrupts nothing, and the prompt waited for a key press (seen in about one test
run in three). The C-level handler writes each signal to a wakeup pipe; the helper reads it and, while the
handler has not run, sends the signal to the main thread again, which interrupts the `select`.
"""
from __future__ import annotations

import os
import signal
import threading

SIGNALS = (signal.SIGTERM, signal.SIGHUP)
NUDGE_S = 0.05              # how long the main thread has to run the handler before the signal is sent again
_unwinding = threading.Event()


class Terminated(KeyboardInterrupt):
    """The process was told to end (SIGTERM, SIGHUP)."""


def _terminate(signum, frame):
    if _unwinding.is_set():
        return
    _unwinding.set()
    raise Terminated(signal.Signals(signum).name)


def _nudge(wakeup: int) -> None:
    main = threading.main_thread().ident
    while True:
        got = {s for s in os.read(wakeup, 64) if s in SIGNALS}
        if got and not _unwinding.wait(NUDGE_S):
            signal.pthread_kill(main, got.pop())


def install(*, unless_handled: bool = False) -> dict:
    """Raise Terminated on SIGTERM and SIGHUP (`unless_handled`: only where nothing handles or ignores them
    yet, as a library does). Main thread only (elsewhere nothing is changed). Returns the handlers replaced."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    _unwinding.clear()
    replaced = {sig: signal.signal(sig, _terminate) for sig in SIGNALS
                if not unless_handled or signal.getsignal(sig) is signal.SIG_DFL}
    if replaced:
        r, w = os.pipe()
        os.set_blocking(w, False)
        previous = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        if previous == -1:
            threading.Thread(target=_nudge, args=(r,), name="throwctl-signals", daemon=True).start()
        else:                                   # ours from an earlier call, or an event loop's: left as it was
            signal.set_wakeup_fd(previous)
            os.close(r)
            os.close(w)
    return replaced
