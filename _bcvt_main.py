"""The ``bcvt`` command's entry point: Ctrl-C and ``kill`` handled from the first
instant, then :func:`bcvt_jax._cli.main`.

SIGINT and SIGTERM end a run at once, whatever it is doing (importing, tracing,
compiling, solving, writing), with one line on stderr, exit status 130 or 143,
and no output or temporary file left behind. This module sits outside the
package because importing ``bcvt_jax`` imports JAX, and the handling must be in
place before that starts.

Python runs its own signal handlers only when the main thread is back in
Python, which it is not while XLA compiles; so the signal number is also
written to a pipe (``signal.set_wakeup_fd``, in C, the moment the signal
arrives) that a thread of ours reads. Either way the process leaves with
``os._exit``: tearing the interpreter down while XLA's threads run is what
used to crash it, and raising KeyboardInterrupt inside JAX's callbacks is
what used to lose the signal.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

_WORDS = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated"}
_LEAVING = threading.Lock()


def main() -> int:
    exit_on_signals()
    from bcvt_jax._cli import main as run

    return run()


def exit_on_signals() -> None:
    """Install the handling above (from the main thread)."""
    read, write = os.pipe()
    os.set_blocking(write, False)
    for s in _WORDS:
        if signal.getsignal(s) is not signal.SIG_IGN:  # nohup, `cmd &` in a script: stay so
            signal.signal(s, lambda signum, frame: _leave(signum))
    signal.set_wakeup_fd(write, warn_on_full_buffer=False)

    def watch() -> None:
        while True:
            got = os.read(read, 1)
            if got and got[0] in _WORDS:  # only signals we handle reach the pipe
                _leave(got[0])

    threading.Thread(target=watch, daemon=True, name="bcvt-signals").start()


def _leave(signum: int) -> None:
    """Remove the run's unfinished outputs (files being renamed into place land
    first) and end the process with 128 + signum."""
    if not _LEAVING.acquire(blocking=False):  # the other path is already on its way out
        return
    files = sys.modules.get("bcvt_jax._io")  # not imported yet: nothing written yet
    try:
        if files is not None:
            files.COMMIT_LOCK.acquire()
            files.discard_pending()
        os.write(2, f"bcvt: {_WORDS[signum]}\n".encode())
    finally:
        os._exit(128 + signum)
