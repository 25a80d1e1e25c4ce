"""The sweep's progress line: tasks done, live success rate, ETA.

One line on a stream (stderr), rewritten in place with ``\\r`` on a
terminal and printed once per finished task elsewhere (logs, pipes)::

    sweep [#########...........] 37/100  converged 30/35 (86%)  refused 2
      crashed 0  eta 4m12s

The success rate is converged over the tasks that ran (all but the
refused). The ETA extrapolates the rate at which this run finished tasks
(records kept from an earlier run, on resume, do not count).
"""

import time

_BAR_WIDTH = 20


def FormatDuration(seconds: float | None) -> str:
    """``"4m12s"``, ``"1h05m"``, ``"9s"``; ``"?"`` when unknown."""
    if seconds is None:
        return "?"
    seconds = max(0, int(round(seconds)))
    if seconds >= 3600:
        return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
    if seconds >= 60:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds}s"


class SweepProgress:
    """Counts finished records and draws the line.

    Args:
      total: number of tasks in the sweep.
      stream: where the line goes (e.g. sys.stderr); None draws nothing.
      clock: time source, s (time.monotonic; tests pass their own).
    """

    def __init__(self, total: int, stream=None, *, clock=time.monotonic):
        self._total = total
        self._stream = stream
        self._clock = clock
        self._start = clock()
        self._counts = {}
        self._done = 0
        self._done_here = 0
        isatty = getattr(stream, "isatty", None)
        self._tty = bool(isatty is not None and isatty())

    def Add(self, outcome: str, *, kept: bool = False) -> None:
        """Counts one finished task; ``kept``: a record from an earlier run."""
        self._counts[outcome] = self._counts.get(outcome, 0) + 1
        self._done += 1
        if not kept:
            self._done_here += 1

    def Line(self) -> str:
        """The progress line, without ``\\r`` or newline."""
        filled = int(_BAR_WIDTH * self._done / max(1, self._total))
        bar = "#" * filled + "." * (_BAR_WIDTH - filled)
        ran = self._done - self._counts.get("refused", 0)
        converged = self._counts.get("converged", 0)
        rate = f"{100 * converged / ran:.0f}%" if ran else "-"
        return (
            f"sweep [{bar}] {self._done}/{self._total}  converged "
            f"{converged}/{ran} ({rate})  refused "
            f"{self._counts.get('refused', 0)}  crashed "
            f"{self._counts.get('crashed', 0)}  eta "
            f"{FormatDuration(self.Eta())}"
        )

    def Eta(self) -> float | None:
        """Seconds until the last task ends, at this run's pace so far."""
        remaining = self._total - self._done
        if remaining <= 0:
            return 0.0
        if self._done_here == 0:
            return None
        elapsed = self._clock() - self._start
        return elapsed / self._done_here * remaining

    def Draw(self) -> None:
        """Writes the line (in place on a terminal)."""
        if self._stream is None:
            return
        if self._tty:
            self._stream.write("\r" + self.Line())
        else:
            self._stream.write(self.Line() + "\n")
        self._stream.flush()

    def Close(self) -> None:
        """Ends the line on a terminal."""
        if self._stream is not None and self._tty:
            self._stream.write("\n")
            self._stream.flush()
