"""A plain progress bar on stderr for the command line (no tqdm): one line redrawn with \\r on a
terminal; on anything else nothing, unless forced, and then a line per tenth."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """Call as bar(label, done, total); finish() ends the line."""

    def __init__(
        self,
        stream: TextIO | None = None,
        enabled: bool | None = None,
        width: int = 30,
        min_interval: float = 0.1,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.enabled = tty if enabled is None else bool(enabled)
        self.tty = tty
        self.width = int(width)
        self.min_interval = float(min_interval)
        self._label = None
        self._t0 = 0.0
        self._last = 0.0
        self._last_tenth = -1

    def __call__(self, label: str, done: float, total: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if label != self._label:
            self.finish()
            self._label, self._t0, self._last, self._last_tenth = label, now, 0.0, -1
        frac = min(max(done / total, 0.0), 1.0) if total > 0 else 1.0
        if self.tty:
            if now - self._last < self.min_interval and done < total:
                return
            self._last = now
            n = int(round(frac * self.width))
            elapsed = now - self._t0
            eta = elapsed * (1.0 - frac) / frac if frac > 0 else 0.0
            self.stream.write(
                f'\r{label} [{"#" * n}{"." * (self.width - n)}] {100 * frac:5.1f}% '
                f'{done}/{total} {elapsed:5.1f}s, ETA {eta:5.1f}s'
            )
        else:
            tenth = int(frac * 10)
            if tenth == self._last_tenth:
                return
            self._last_tenth = tenth
            self.stream.write(f'{label}: {100 * frac:3.0f}% ({done}/{total})\n')
        self.stream.flush()

    def finish(self) -> None:
        if self.enabled and self.tty and self._label is not None:
            self.stream.write('\n')
            self.stream.flush()
        self._label = None
