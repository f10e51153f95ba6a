"""Stopping a job cleanly: Ctrl-C, SIGTERM and a wall-clock time limit (docs/design.md §5).

``stop_guard()`` turns SIGINT and SIGTERM into ``Interrupted``, and ``time_limit(s)`` the end
of a wall-clock limit (a SIGALRM timer) into ``TimeLimitReached``; both are ``JobStopped``,
BaseExceptions, so no ``except Exception`` of a stage swallows them. CasADi polls Python's
signal handlers once per IPOPT iteration, ends the solve there and returns it as
failed, dropping the exception: code that calls a solver calls ``reraise()`` after it.
A library can also swallow the exception where the handler raised it (SWIG's argument
conversion inside a CasADi call tries the next overload): the limit's timer therefore keeps
ticking every ``TICK_S`` after it ran out and re-raises until the stop gets through.
``deferred()`` holds the signals back around a commit that must not be cut in two.

Signal handlers belong to the process: both work in the main thread only, and the stop they
record is module state. The CLI opens them; without them nothing changes.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import sys
import threading
from contextlib import contextmanager

SIGNAL_EXIT = {signal.SIGINT: 130, signal.SIGTERM: 143}  # 128 + signal number


class JobStopped(BaseException):
    """The job was stopped from outside (a signal or the time limit), not by a failure."""


class Interrupted(JobStopped):
    """SIGINT or SIGTERM arrived; exit_code is 130 or 143."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.exit_code = SIGNAL_EXIT.get(self.signum, 128 + self.signum)
        super().__init__(f"interrupted by {signal.Signals(self.signum).name}")


class TimeLimitReached(JobStopped):
    """The job-wide time limit (seconds) ran out."""

    def __init__(self, limit_s: float):
        self.limit_s = float(limit_s)
        super().__init__(f"time limit of {self.limit_s:g} s reached")


_pending: list[JobStopped] = []  # the stop recorded by the handlers below (at most one)


def reraise() -> None:
    """Raise the recorded stop, if any (after a solver swallowed it); else do nothing."""
    if _pending:
        raise _pending[0]


def _on_signal(signum, frame):
    if signum != signal.SIGALRM:
        _pending[:] = [Interrupted(signum)]  # an interrupt overrides a time limit
    elif not _limit[0]:
        return  # a late tick of a limit that has ended
    elif not _pending:
        _pending.append(TimeLimitReached(_limit[0]))
    if _deferring[0]:
        return  # recorded; raised when the outermost deferred() ends
    if signum == signal.SIGALRM and (sys.exc_info()[1] is _pending[0] or (
            frame is not None and frame.f_code.co_filename == __file__)):
        return  # on its way up (a finally / __exit__ runs), or in time_limit itself
    raise _pending[0]


_limit = [0.0]  # the armed time limit (s), for the message; 0 when none is armed
TICK_S = 0.05  # after the limit ran out: the stop is raised again this often until it is seen
_deferring = [0]  # depth of deferred() blocks: a stop is recorded there, raised at their end


def _check_main_thread(what: str) -> None:
    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError(f"{what} needs the main thread (signal handlers run there)")


HARD_STOP_S = 1.0  # grace for the main thread to stop by itself after SIGINT / SIGTERM
_scratch: set[str] = set()  # temporary directories to remove on a hard stop


def register_scratch(path) -> None:
    """A temporary directory that a hard stop removes (release_scratch removes it normally)."""
    _scratch.add(str(path))


def release_scratch(path) -> None:
    """Remove a temporary directory registered by register_scratch (if it is still there)."""
    _scratch.discard(str(path))
    shutil.rmtree(path, ignore_errors=True)


@contextmanager
def stop_guard(grace_s: float = HARD_STOP_S):
    """Within: SIGINT and SIGTERM raise Interrupted; the previous handlers come back on exit.

    Python runs handlers between bytecodes only, and a solver can spend seconds in C code
    between two polls (one IPOPT iteration of a large NLP). A watchdog thread is woken by the
    signal itself (signal.set_wakeup_fd); if the guarded block has not ended grace_s later,
    it removes the registered scratch directories and exits the process with 130 / 143. OUT
    is then as it was: outputs are moved in with signals held back (deferred)."""
    _check_main_thread("stop_guard")
    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    rsock, wsock = socket.socketpair()
    wsock.setblocking(False)
    old_fd = signal.set_wakeup_fd(wsock.fileno(), warn_on_full_buffer=False)
    done = threading.Event()

    def watchdog():
        # This thread must never take the signals itself (the main thread holds them back
        # inside deferred(); the kernel may hand a process signal to any thread that does not).
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM, signal.SIGALRM})
        while True:
            data = rsock.recv(64)
            if done.is_set() or not data:
                return
            sigs = [b for b in data if b in SIGNAL_EXIT]
            if not sigs:
                continue  # SIGALRM
            while not done.wait(grace_s) and _deferring[0]:
                pass  # a commit is under way: it ends by itself, then the stop is raised
            if done.is_set():
                continue  # the main thread stopped in time
            for path in list(_scratch):
                shutil.rmtree(path, ignore_errors=True)
            name = signal.Signals(sigs[-1]).name
            os.write(2, f"vsplan: interrupted by {name}; stopped hard after {grace_s:g} s in "
                     "a solver call; the outputs in OUT are as they were\n".encode())
            os._exit(SIGNAL_EXIT[sigs[-1]])

    thread = threading.Thread(target=watchdog, name="vsplan-stop-watchdog", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        signal.set_wakeup_fd(old_fd)
        try:
            wsock.send(b"\0")  # wake the watchdog so that it returns
        except OSError:
            pass
        thread.join(1.0)
        rsock.close()
        wsock.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
        _pending.clear()


class time_limit:
    """Within: TimeLimitReached is raised when `seconds` (wall clock) have passed; None: no
    limit. On exit the timer is cancelled and a reached limit forgotten.

    A class, not a generator: its __exit__ runs in this file, where a tick never raises, so
    the timer is always cancelled (contextlib's frames would not be exempt)."""

    def __init__(self, seconds: float | None):
        if seconds is not None and not seconds > 0:
            raise ValueError(f"time limit must be > 0 s, got {seconds}")
        self.seconds = seconds

    def __enter__(self):
        if self.seconds is not None:
            _check_main_thread("time_limit")
            self._previous = signal.signal(signal.SIGALRM, _on_signal)
            _limit[0] = float(self.seconds)
            signal.setitimer(signal.ITIMER_REAL, float(self.seconds), TICK_S)
        return self

    def __exit__(self, *exc) -> None:
        if self.seconds is not None:
            _limit[0] = 0.0
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, self._previous)
            _pending[:] = [s for s in _pending if not isinstance(s, TimeLimitReached)]


@contextmanager
def deferred():
    """Hold SIGINT, SIGTERM and a time limit back inside: a stop that arrives is recorded and
    raised when the outermost block ends (main thread; elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _deferring[0] += 1
    try:
        yield
    finally:
        _deferring[0] -= 1
    if not _deferring[0]:
        reraise()
