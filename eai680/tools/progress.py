"""Progress of a long run on stderr, never on stdout (which may be piped to a file).

On a terminal the line updates in place once a run has taken TTY_AFTER seconds and is
cleared at the end; otherwise (stderr redirected) a plain "progress:" line is written
every PLAIN_EVERY seconds once a run has taken PLAIN_AFTER seconds, so a log shows that
a long run is alive without a short run writing anything.
"""
from __future__ import annotations

import sys
import time

TTY_AFTER = 1.0     # s before a terminal shows the progress line
PLAIN_AFTER = 5.0   # s before redirected stderr gets a first line
PLAIN_EVERY = 10.0  # s between lines on redirected stderr


class RunProgress:
    """The solver's progress callback: progress(T, T_end, steps, wall)."""

    def __init__(self, stream=None, clock=time.monotonic):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.clock = clock
        self.shown = False
        self.next_plain = PLAIN_AFTER

    def __call__(self, T, T_end, steps, wall):
        pct = 100.0 * T / T_end if T_end > 0 else 100.0
        text = f"progress: T = {T:.6g} of {T_end:.6g} s ({pct:.0f} %), {steps} steps, {wall:.0f} s"
        if self.tty:
            if wall >= TTY_AFTER:
                self.stream.write("\r" + text + "\x1b[K")
                self.stream.flush()
                self.shown = True
        elif wall >= self.next_plain:
            self.stream.write(text + "\n")
            self.stream.flush()
            self.next_plain = wall + PLAIN_EVERY

    def done(self):
        """Clear the terminal line (a redirected stream keeps its lines)."""
        if self.tty and self.shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self.shown = False
