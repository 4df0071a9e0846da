"""Ctrl-C: stop cleanly, say what was done, leave workers no orphans.

A long command (render, run, ablate, track) catches ``KeyboardInterrupt``
where it knows how far it got and raises :class:`Stopped` with one line for
the user ("stopped after 12 of 105 frames; rerun the same command to
resume"); the CLI prints it and exits 130. Worker processes ignore SIGINT
(:func:`ignore_sigint` as their pool initializer's first step), so that only
the parent handles it and terminates them, instead of every worker printing
its own traceback.
"""
from __future__ import annotations

import signal

__all__ = ["Stopped", "ignore_sigint", "EXIT_INTERRUPTED"]

#: the shell's convention for a command ended by SIGINT (128 + 2)
EXIT_INTERRUPTED = 130


class Stopped(KeyboardInterrupt):
    """Interrupted by the user; ``str()`` says what was done and how to go on."""


def ignore_sigint() -> None:
    """Let the parent process alone answer Ctrl-C (call first in a worker)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
