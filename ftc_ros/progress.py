"""Progress of long work, one helper for every command (graph runs, the demo, offline runs).

On a terminal a tqdm bar (steps, simulated time, rate, ETA); otherwise (CI logs,
a pipe) one plain line every ``every_s`` seconds and one at the end, so logs stay
readable. ``FTC_ROS_PROGRESS=0`` turns it off, ``=line`` forces the lines.

    with Progress(total=K, dt=scn.dt, desc='lockstep') as bar:
        bar.update(k)          # absolute step reached
"""
from __future__ import annotations

import os
import sys
import time
from typing import Optional, TextIO


def _fmt_s(s: float) -> str:
    if s != s or s == float('inf'):
        return '?'
    s = int(round(s))
    return f'{s // 60}:{s % 60:02d}' if s >= 60 else f'{s} s'


class Progress:
    """Steps done out of ``total`` (each ``dt`` s of simulated time).

    ``dt=None``: work that is not simulated time (``unit``: what is counted, e.g.
    ``B`` for the bytes of a bag being read, ``figure``).
    """

    def __init__(self, total: int, dt: Optional[float], desc: str = '',
                 stream: Optional[TextIO] = None, every_s: float = 5.0, enabled: bool = True,
                 unit: str = 'step'):
        self.total = max(int(total), 1)
        self.dt = float(dt) if dt else None
        self.unit = unit
        self.desc = desc
        self.stream = stream or sys.stderr
        self.every_s = float(every_s)
        self.step = 0
        self.t0 = time.monotonic()
        self._last_line = self.t0
        how = os.environ.get('FTC_ROS_PROGRESS', '')
        self.enabled = how != '0' and bool(enabled)
        self.bar = None
        #: extra text after the counts (e.g. a campaign's cases by status)
        self.postfix = ''
        if self.enabled and how != 'line' and getattr(self.stream, 'isatty', lambda: False)():
            try:
                from tqdm import tqdm
            except ImportError:         # pragma: no cover - tqdm is in requirements
                tqdm = None
            if tqdm is not None:
                tqdm.monitor_interval = 0    # no monitor thread (runs fork worker processes)
                self.bar = tqdm(total=self.total, desc=desc, unit=unit, file=self.stream,
                                dynamic_ncols=True, smoothing=0.1, leave=True,
                                unit_scale=unit == 'B', unit_divisor=1024 if unit == 'B' else 1000)

    def rate(self) -> float:
        """Steps per second since the start."""
        return self.step / max(time.monotonic() - self.t0, 1e-9)

    def line(self) -> str:
        """The plain progress line."""
        r = self.rate()
        eta = (self.total - self.step) / r if r > 0 else float('inf')
        tail = f'elapsed {_fmt_s(time.monotonic() - self.t0)}, ETA {_fmt_s(eta)}'
        if self.dt is None:
            if self.unit == 'B':
                return (f'{self.desc}: {self.step / 2**20:.1f} of {self.total / 2**20:.1f} MiB, '
                        f'{r / 2**20:.1f} MiB/s, {tail}')
            extra = f' ({self.postfix})' if self.postfix else ''
            per = f', {r:.2f} {self.unit}s/s' if self.unit == 'case' else ''
            return f'{self.desc}: {self.step}/{self.total} {self.unit}s{extra}{per}, {tail}'
        return (f'{self.desc}: step {self.step}/{self.total} (t = {self.step * self.dt:.1f} s '
                f'of {self.total * self.dt:.1f} s), {r:.0f} steps/s, {tail}')

    def update(self, step: int) -> None:
        """The work reached ``step`` (absolute; never moves back)."""
        step = min(max(int(step), self.step), self.total)
        if not self.enabled or step == self.step:
            self.step = step
            return
        if self.bar is not None:
            self.bar.update(step - self.step)
            self.step = step
            if self.dt is not None:
                self.bar.set_postfix_str(f't = {step * self.dt:.1f} s', refresh=False)
            elif self.postfix:
                self.bar.set_postfix_str(self.postfix, refresh=False)
            return
        self.step = step
        now = time.monotonic()
        if now - self._last_line >= self.every_s:
            self._last_line = now
            print(self.line(), file=self.stream, flush=True)

    def close(self) -> None:
        """Final state (the bar closed, or a last line)."""
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        else:
            print(self.line(), file=self.stream, flush=True)
        self.enabled = False

    def __enter__(self) -> 'Progress':
        return self

    def __exit__(self, *exc) -> None:
        self.close()
