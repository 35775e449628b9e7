"""A warm process that forks restarted nodes (``ftc-ros run --respawn``): no start-up cost.

A node process spends about 1.7 s (2.7 s beside a running realtime graph on 2 cores)
before its first message: the interpreter, the imports (rclpy, numpy, scipy,
numba), the scenario and the compiled kernels. For a controller that is down, that
is time in which the plant's unstable mode runs on a held input. The zygote does
all of it once, at the start of the run, and then waits: on ``start`` it forks, and
the child -- already warm -- runs the node's ``main`` with the node's usual command
line (``--ros-args`` ...). A restart then costs the fork, ``rclpy.init``, the node's
construction and discovery.

The zygote never imports rclpy (its C extension starts threads) and runs numpy's
BLAS with one thread (OPENBLAS_NUM_THREADS=1, set by the launcher), so it is
single-threaded when it forks; it reports its thread count with each fork. A child
sets its own session, follows the zygote's death (PR_SET_PDEATHSIG, SIGTERM), writes
to the node's log and ends with ``os._exit``.

Protocol (JSON lines; stdin from the launcher, stdout to it):
``{"start": NAME, "argv": [...], "log": PATH}`` -> ``{"pid": PID, "name": NAME}``;
the zygote reaps its children and reports ``{"exit": PID, "code": CODE}`` (CODE < 0:
killed by signal -CODE, as subprocess does) as soon as one ends: SIGCHLD wakes its
wait (``signal.set_wakeup_fd`` on a pipe it waits on beside stdin; it used to look
every 20 ms, 50 wakes a second through a whole run). End of stdin ends the zygote.
"""
from __future__ import annotations

import ctypes
import importlib
import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

#: the node modules a zygote can start (their ``main(argv)``)
MODULES = {'failure_injector': 'ftc_ros.nodes.failure_injector',
           'adaptive_controller': 'ftc_ros.nodes.adaptive_controller',
           'reference_model': 'ftc_ros.nodes.reference_model'}
PR_SET_PDEATHSIG = 1


def _threads() -> int:
    return len(os.listdir('/proc/self/task'))


def _warm(params_file: str) -> None:
    """Load the scenario, its kernels and roles, and the message modules; not rclpy.

    Loading rclpy's C extension starts two threads (measured: 1 -> 3), and a process
    must not fork with threads that may hold locks; the child imports rclpy and the
    node module itself (about 0.2 s).
    """
    from .scenario import load_scenario
    from .systems import system_of
    scn = load_scenario(params_file)
    system = system_of(scn)
    system.warm_up(scn)
    system.roles(scn)                   # the roles' own lazy imports (scipy.linalg, ...)
    import diagnostic_msgs.msg  # noqa: F401 - imported for the children
    import ftc_msgs.msg  # noqa: F401
    import ftc_msgs.srv  # noqa: F401
    import std_msgs.msg  # noqa: F401


def _child(name: str, argv: List[str], log: str) -> None:
    """In the forked child: the node's main, then exit (never returns)."""
    code = 1
    try:
        os.setsid()
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.close(devnull)
        sys.stdin = open(0)
        sys.stdout = open(1, 'w', buffering=1)
        sys.stderr = open(2, 'w', buffering=1)
        signal.set_wakeup_fd(-1)            # the zygote's SIGCHLD pipe (main) is not ours
        for wake_fd in _WAKE_FDS:
            os.close(wake_fd)
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD):
            signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        # a standby's takeover request waits, pending, for its sigwait thread (nodes/
        # checkpoint.py, Standby); blocked before any thread exists, so no thread takes it
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGUSR1})
        sys.argv = list(argv)
        code = int(importlib.import_module(MODULES[name]).main(list(argv)) or 0)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # noqa: BLE001 - the child must end here whatever happened
        import traceback
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


#: the zygote's SIGCHLD wake pipe (read end, write end), closed in its children
_WAKE_FDS: List[int] = []

#: the longest wait between two looks for exited children (a lost wake is still seen)
REAP_MAX_S = 1.0


def _send(obj) -> None:
    sys.stdout.write(json.dumps(obj) + '\n')
    sys.stdout.flush()


def main(argv: Optional[List[str]] = None) -> int:
    """``python -m ftc_ros.zygote PARAMS_FILE``: warm up, then serve starts until EOF."""
    args = sys.argv[1:] if argv is None else argv
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)     # ends with the launcher
    t0 = time.monotonic()
    _warm(args[0])
    _send({'ready': True, 'warm_s': time.monotonic() - t0, 'threads': _threads()})
    children: Dict[int, str] = {}
    buf = b''
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    _WAKE_FDS[:] = [wake_r, wake_w]
    signal.signal(signal.SIGCHLD, lambda signum, frame: None)   # a handler: the fd is written
    signal.set_wakeup_fd(wake_w, warn_on_full_buffer=False)
    while True:
        for pid in list(children):
            try:
                done, status = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                done, status = pid, 0
            if done:
                children.pop(pid)
                code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else \
                    os.WEXITSTATUS(status)
                _send({'exit': pid, 'code': code})
        ready, _, _ = select.select([0, wake_r], [], [], REAP_MAX_S)
        if wake_r in ready:
            try:
                while os.read(wake_r, 512):
                    pass
            except BlockingIOError:
                pass
        if 0 not in ready:
            continue
        chunk = os.read(0, 65536)
        if not chunk:
            break
        buf += chunk
        while b'\n' in buf:
            line, buf = buf.split(b'\n', 1)
            req = json.loads(line)
            threads = _threads()
            pid = os.fork()
            if pid == 0:
                _child(req['start'], req['argv'], req['log'])
            children[pid] = req['start']
            _send({'pid': pid, 'name': req['start'], 'threads': threads})
    for pid in children:        # the launcher has gone or closed us: stop what is left
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    return 0


class Zygote:
    """The launcher's side: start the zygote, fork nodes through it, follow their exits."""

    def __init__(self, params_file: Path, env: Dict[str, str], log: Path,
                 timeout_s: float = 120.0):
        env = dict(env, OPENBLAS_NUM_THREADS='1')
        self.log = open(log, 'w')
        self.proc = subprocess.Popen([sys.executable, '-m', 'ftc_ros.zygote', str(params_file)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.log, env=env, start_new_session=True)
        self.exits: Dict[int, int] = {}
        self._buf = b''
        self.info = self._wait(lambda m: 'ready' in m, timeout_s)

    def _read(self, timeout: float) -> List[dict]:
        out = []
        fd = self.proc.stdout.fileno()
        ready, _, _ = select.select([fd], [], [], timeout)
        if ready:
            chunk = os.read(fd, 65536)
            if not chunk:
                raise RuntimeError(f'zygote ended (exit code {self.proc.poll()}); see its log')
            self._buf += chunk
        while b'\n' in self._buf:
            line, self._buf = self._buf.split(b'\n', 1)
            msg = json.loads(line)
            if 'exit' in msg:
                self.exits[int(msg['exit'])] = int(msg['code'])
            out.append(msg)
        return out

    def _wait(self, pred, timeout_s: float) -> dict:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            for msg in self._read(0.05):
                if pred(msg):
                    return msg
            if self.proc.poll() is not None:
                raise RuntimeError(f'zygote exited with code {self.proc.returncode} (its log: '
                                   f'{self.log.name})')
        raise RuntimeError(f'zygote: no answer within {timeout_s:g} s')

    def start(self, name: str, argv: List[str], log: Path) -> 'ForkedNode':
        """Fork node ``name`` with ``argv``; its output appended to ``log``."""
        self.proc.stdin.write((json.dumps({'start': name, 'argv': list(argv),
                                           'log': str(log)}) + '\n').encode())
        self.proc.stdin.flush()
        msg = self._wait(lambda m: m.get('name') == name and 'pid' in m, 10.0)
        return ForkedNode(self, int(msg['pid']))

    def close(self) -> None:
        """End the zygote (it stops any child still running)."""
        try:
            self.proc.stdin.close()
            self.proc.wait(5.0)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()
        self.log.close()


class ForkedNode:
    """A node forked by the zygote, with the parts of subprocess.Popen the launcher uses."""

    def __init__(self, zygote: Zygote, pid: int):
        self.zygote, self.pid = zygote, pid
        self.returncode: Optional[int] = None

    def poll(self) -> Optional[int]:
        """The exit code once the zygote has reported it, else None."""
        if self.returncode is None:
            try:
                self.zygote._read(0.0)
            except RuntimeError:
                pass
            if self.pid in self.zygote.exits:
                self.returncode = self.zygote.exits[self.pid]
            elif self.zygote.proc.poll() is not None and not _alive(self.pid):
                self.returncode = -signal.SIGKILL    # the zygote is gone: no report will come
        return self.returncode

    def send_signal(self, sig: int) -> None:
        """Signal the node (nothing if it has ended)."""
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def kill(self) -> None:
        """SIGKILL."""
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout: Optional[float] = None) -> int:
        """Its exit code; subprocess.TimeoutExpired after ``timeout`` s."""
        t_end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if t_end is not None and time.monotonic() > t_end:
                raise subprocess.TimeoutExpired(f'pid {self.pid}', timeout)
            time.sleep(0.01)
        return self.returncode


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        return True
    except ProcessLookupError:
        return False


if __name__ == '__main__':
    raise SystemExit(main())
