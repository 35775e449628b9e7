"""Shared test fixtures: ROS isolation, the repo's paths, helper processes."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'
KAMALI = CONFIG / 'kamali2017.yaml'

# Every test process talks only to itself: loopback discovery and its own domain.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(110 + os.getpid() % 100))
os.environ.setdefault('MPLBACKEND', 'Agg')

# The tests stop their runs with SIGINT, as Ctrl-C does. A suite started in the background
# by a shell without job control (`./dev test &`, `nohup`) inherits SIGINT ignored, and so
# would every node and launcher it starts (an ignored signal stays ignored across exec):
# the SIGINT would do nothing and those tests fail. The default disposition is put back
# here, so the children get it.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture
def domain_id(request) -> int:
    """A ROS_DOMAIN_ID of this test's own (set in os.environ for child processes)."""
    did = 1 + (abs(hash(request.node.nodeid)) + os.getpid()) % 100
    old = os.environ.get('ROS_DOMAIN_ID')
    os.environ['ROS_DOMAIN_ID'] = str(did)
    yield did
    if old is None:
        os.environ.pop('ROS_DOMAIN_ID', None)
    else:
        os.environ['ROS_DOMAIN_ID'] = old


class Procs:
    """Processes a test starts; all are stopped (SIGINT, then SIGKILL) at teardown."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.items = []

    def start(self, args, name='proc', env=None):
        log = self.tmp / f'{name}.log'
        fh = open(log, 'w')
        p = subprocess.Popen([str(a) for a in args], stdout=fh, stderr=subprocess.STDOUT,
                             env={**os.environ, **(env or {})}, start_new_session=True)
        p.log = log
        self.items.append(p)
        return p

    def stop_all(self):
        for p in self.items:
            if p.poll() is None:
                p.send_signal(2)
        t_end = time.monotonic() + 10
        for p in self.items:
            try:
                p.wait(max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def kill_run_leftovers(out: Path) -> None:
    """SIGKILL any node process of the run in ``out`` still alive (launch.kill_leftover_nodes)."""
    from ftc_ros.launch import kill_leftover_nodes
    kill_leftover_nodes(out)


@pytest.fixture(scope='session')
def compiled_kernels():
    """Every kernel of both shipped systems compiled once into numba's on-disk cache.

    Nodes a test starts then load it instead of compiling side by side on a cold
    cache (a fresh CI machine), which can outlast any start-up wait. numba keys its
    cache on the path a module was imported from: the test process imports ftc_ros
    from the source tree, the installed nodes through build/ftc_ros (a link to it), so
    the kernels are compiled from both, each in a process started in the directory
    that gives that import (the source tree's root, and / ).
    """
    code = ('import sys\nfrom ftc_ros.scenario import load_scenario\n'
            'from ftc_ros.systems import system_of\n'
            'for cfg in sys.argv[1:]:\n'
            '    scn = load_scenario(cfg)\n    system_of(scn).warm_up(scn)\n')
    for cwd in (ROOT, '/'):
        subprocess.run([sys.executable, '-c', code, *map(str, sorted(CONFIG.glob('*.yaml')))],
                       cwd=cwd, check=True, timeout=600)


@pytest.fixture
def procs(tmp_path, compiled_kernels):
    """Start helper processes; every one is cleaned up after the test."""
    ps = Procs(tmp_path)
    yield ps
    ps.stop_all()


def node_exe(name: str) -> str:
    """A node executable resolved as `ros2 run ftc_ros NAME` does."""
    from ament_index_python import get_package_prefix
    return str(Path(get_package_prefix('ftc_ros')) / 'lib' / 'ftc_ros' / name)


def python() -> str:
    """The interpreter running the tests."""
    return sys.executable


# -- why a flaky test was rerun (pytest-rerunfailures keeps only the last try's report) ----

_RERUNS = []


def pytest_runtest_logreport(report):
    """Keep the failure of every try that pytest-rerunfailures reran."""
    if report.outcome == 'rerun':
        crash = getattr(report.longrepr, 'reprcrash', None)
        text = crash.message if crash is not None else str(report.longrepr)
        _RERUNS.append((report.nodeid, text.strip().splitlines()[:12]))


def pytest_terminal_summary(terminalreporter):
    """Print those failures at the end of the run (a rerun that passed is still a signal)."""
    if _RERUNS:
        terminalreporter.section('reruns and why')
        for nodeid, lines in _RERUNS:
            terminalreporter.write_line(f'RERUN {nodeid}:')
            for line in lines:
                terminalreporter.write_line(f'    {line}')
