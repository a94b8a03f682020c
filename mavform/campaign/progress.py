"""The campaign's progress line: done / total, rate and ETA; a bar redrawn in place on a terminal, a plain line
every few seconds otherwise (a log file or a pipe gets no carriage returns). I/O at the edge (it writes to the
stream it is given; the clock is a parameter)."""

from __future__ import annotations

import math

#: seconds between redraws on a terminal, and between lines when the stream is not a terminal
TTY_INTERVAL_S, PLAIN_INTERVAL_S = 0.2, 5.0
BAR_WIDTH = 30


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s" if m else f"{s}s"


class Progress:
    """``update(done, errors, now)`` as results arrive; ``close(now)`` prints the final line.

    ``done0`` runs were done before this session (``--resume``): the rate counts only this session's."""

    def __init__(self, total: int, done0: int, stream, now: float, *, tty: bool | None = None):
        self.total, self.done0, self.stream, self.t0 = total, done0, stream, now
        self.tty = stream.isatty() if tty is None else tty
        self.done, self.errors, self._last = done0, 0, -math.inf

    def line(self, now: float) -> str:
        elapsed = max(now - self.t0, 1e-9)
        rate = (self.done - self.done0) / elapsed
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        frac = self.done / self.total if self.total else 1.0
        head = f"campaign {self.done}/{self.total} {frac:4.0%}"
        if self.tty:
            filled = int(round(frac * BAR_WIDTH))
            head = f"campaign [{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {self.done}/{self.total}"
        return (f"{head}  {rate:.2f} runs/s  elapsed {_duration(elapsed)}  ETA {_duration(eta)}"
                f"  errors {self.errors}")

    def update(self, done: int, errors: int, now: float) -> None:
        self.done, self.errors = done, errors
        if now - self._last < (TTY_INTERVAL_S if self.tty else PLAIN_INTERVAL_S):
            return
        self._last = now
        self.stream.write(("\r" + self.line(now) + "\x1b[K") if self.tty else self.line(now) + "\n")
        self.stream.flush()

    def close(self, now: float) -> None:
        self.stream.write(("\r" + self.line(now) + "\x1b[K\n") if self.tty else self.line(now) + "\n")
        self.stream.flush()
