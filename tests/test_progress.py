"""Progress output: a bar on a terminal, a throttled line without one (ftc_ros.progress)."""
from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ftc_ros import progress

ROOT = Path(__file__).resolve().parents[1]


class _Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def test_lines_without_a_terminal_are_throttled(monkeypatch):
    """Not a TTY: one line per ``every_s`` of wall time, however many updates, one at the end."""
    monkeypatch.delenv('FTC_ROS_PROGRESS', raising=False)
    clock = _Clock()
    monkeypatch.setattr(progress.time, 'monotonic', clock)
    out = io.StringIO()
    bar = progress.Progress(total=10_000, dt=1e-3, desc='offline', stream=out, every_s=5.0)
    for k in range(1, 10_001):
        clock.t += 12.0 / 10_000            # 12 s of wall time in 10 000 updates
        bar.update(k)
    bar.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 3                  # at 5 s, at 10 s, and the final one
    assert lines[0].startswith('offline: step 4') and 't = 4.' in lines[0]
    assert lines[-1].startswith('offline: step 10000/10000 (t = 10.0 s of 10.0 s)')
    assert '\r' not in out.getvalue()


def test_off_and_forced_lines(monkeypatch):
    """``FTC_ROS_PROGRESS=0`` prints nothing; ``=line`` prints lines even on a terminal."""
    monkeypatch.setenv('FTC_ROS_PROGRESS', '0')
    out = io.StringIO()
    with progress.Progress(total=10, dt=0.1, stream=out) as bar:
        bar.update(10)
    assert out.getvalue() == ''
    monkeypatch.setenv('FTC_ROS_PROGRESS', 'line')
    master, slave = os.openpty()
    with os.fdopen(slave, 'w') as tty:
        with progress.Progress(total=10, dt=None, unit='figure', desc='figures',
                               stream=tty) as bar:
            assert bar.bar is None
            bar.update(10)
    assert _read_all(master).decode().strip().startswith('figures: 10/10 figures')
    os.close(master)


def _read_all(master: int) -> bytes:
    """Everything written to a pseudo-terminal whose slave end is closed.

    One ``os.read`` returns what the line discipline has passed on so far, which may be
    the first write only; reading until EIO (the slave is closed and drained) gets all.
    """
    out = b''
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:
            return out
        if not data:
            return out
        out += data


def test_a_terminal_gets_a_bar(monkeypatch):
    """A pseudo-terminal: a tqdm bar with the steps, the rate and the simulated time."""
    monkeypatch.delenv('FTC_ROS_PROGRESS', raising=False)
    master, slave = os.openpty()
    with os.fdopen(slave, 'w') as tty:
        with progress.Progress(total=1000, dt=1e-3, desc='offline', stream=tty) as bar:
            assert bar.bar is not None
            bar.update(500)
            bar.bar.refresh()
            bar.update(1000)
    text = _read_all(master).decode(errors='replace')
    os.close(master)
    assert 'offline' in text and '\r' in text
    assert '1000/1000' in text and 't = 1.0 s' in text


def _ftc_ros_cmd() -> list[str]:
    exe = Path(sys.prefix) / 'bin' / 'python'
    return [str(exe), '-m', 'ftc_ros.cli']


@pytest.mark.parametrize('terminal', [True, False])
def test_ftc_ros_run_shows_progress(tmp_path, terminal):
    """``ftc-ros run`` (offline): a bar on a pseudo-terminal; plain, few lines in a pipe."""
    env = dict(os.environ)
    env.pop('FTC_ROS_PROGRESS', None)
    cmd = _ftc_ros_cmd() + ['run', str(ROOT / 'config' / 'kamali2017.yaml'), '--out',
                            str(tmp_path / 'run'), '--no-baselines',
                            '--set', 'scenario.duration=20']
    if terminal:
        master, slave = os.openpty()
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=slave, stderr=slave,
                                env=env, cwd=ROOT)
        os.close(slave)
        chunks = []
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:                 # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        rc = proc.wait(timeout=300)
        os.close(master)
        text = b''.join(chunks).decode(errors='replace')
        assert rc == 0, text[-2000:]
        assert 'offline' in text and '40000/40000' in text and '\r' in text
        assert 'step/s' in text or 'it/s' in text
    else:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        lines = [ln for ln in proc.stderr.splitlines() if ln.startswith('offline: step')]
        assert '\r' not in proc.stderr
        assert 1 <= len(lines) <= 3         # a 20 s run: the final line (and one per 5 s)
        assert lines[-1].startswith('offline: step 40000/40000 (t = 20.0 s of 20.0 s)')
