"""The spin loop of run_nodes: signals inside callbacks (ftc_ros.nodes.interrupt), loop timers.

CI once saw ``[FATAL] Exception in 'timers' callback`` from a plant that got SIGINT
while its start-up timer logged: rclpy's handler had shut the context down under it.
"""

import signal
import subprocess
import sys
import textwrap
import time

import pytest

from ftc_ros.nodes import interrupt


class _Context:
    def __init__(self, ok: bool):
        self._ok = ok

    def ok(self) -> bool:
        return self._ok


def _raise(exc):
    def cb(*_args):
        raise exc
    return cb


def test_guard_records_an_interrupt_and_drops_errors_only_once_the_context_is_down():
    interrupt.reset()
    interrupt.guard(_Context(True), _raise(KeyboardInterrupt()))()
    assert interrupt.requested()
    interrupt.reset()
    assert not interrupt.requested()
    with pytest.raises(RuntimeError, match='real'):        # a live context: a real failure
        interrupt.guard(_Context(True), _raise(RuntimeError('real')), 'subscription')(1)
    interrupt.guard(_Context(False), _raise(RuntimeError('context invalid')), 'subscription')(1)
    assert not interrupt.requested()
    response = object()
    served = interrupt.guard(_Context(True), _raise(KeyboardInterrupt()), 'service')
    assert served(object(), response) is response and interrupt.requested()
    interrupt.reset()
    assert interrupt.guard(_Context(True), lambda req, resp: 7, 'service')(1, 2) == 7
    with pytest.raises(ValueError, match='kind'):
        interrupt.guard(_Context(True), print, 'action')


# a node whose timer callback takes 0.3 s of every 0.31 s, then publishes and logs: a
# signal sent once it runs lands inside the callback almost surely
CHILD = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from rclpy.node import Node
    from std_msgs.msg import String
    from ftc_ros.nodes.common import create_timer, run_nodes

    marker = Path(sys.argv[1])

    class Slow(Node):
        def __init__(self):
            super().__init__('slow_callbacks')
            self.pub = self.create_publisher(String, 'slow', 10)
            create_timer(self, 0.01, self._tick)

        def _tick(self):
            marker.touch()
            time.sleep(0.3)
            self.pub.publish(String(data='tick'))
            self.get_logger().info('tick')

    raise SystemExit(run_nodes([Slow], sys.argv[:1]))
""")


def start_script(script: str, marker, log, *args) -> subprocess.Popen:
    """``python -c script marker *args``, its output in ``log``; back once it made ``marker``."""
    with log.open('w') as out:
        p = subprocess.Popen([sys.executable, '-c', script, str(marker), *args], stdout=out,
                             stderr=subprocess.STDOUT)
    t_end = time.monotonic() + 60
    while not marker.exists() and p.poll() is None and time.monotonic() < t_end:
        time.sleep(0.02)
    if not marker.exists():
        p.kill()
        p.wait()
        raise AssertionError(log.read_text())
    return p


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_inside_a_callback_ends_the_node_without_an_error(sig, tmp_path, domain_id):
    log = tmp_path / 'child.log'
    p = start_script(CHILD, tmp_path / 'in_callback', log)
    try:
        time.sleep(0.1)                 # inside the 0.3 s callback now
        p.send_signal(sig)
        assert p.wait(20) == 0, log.read_text()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    text = log.read_text()
    for word in ('Traceback', 'FATAL', 'Error', 'Exception'):
        assert word not in text, text


def test_loop_timer_keeps_the_rcl_schedule_and_skips_the_deadlines_it_missed():
    from ftc_ros.nodes import common
    calls = []
    t = common.LoopTimer(0.005, lambda: calls.append(1), _Context(True))
    t0 = t.next
    t.fire(t0 + 0.001)                  # on time: the next deadline one period on
    assert t.next == pytest.approx(t0 + 0.005) and len(calls) == 1
    t.fire(t0 + 0.0175)                 # 2.5 periods late: one call, the missed ones skipped
    assert t.next == pytest.approx(t0 + 0.020) and len(calls) == 2
    common._LOOP_TIMERS[:] = [t]
    t.cancel()
    assert not t.active and common._LOOP_TIMERS == []
    assert common._run_due_timers() == 0.1
    raising = common.LoopTimer(0.005, _raise(KeyboardInterrupt()), _Context(True))
    interrupt.reset()
    raising.fire(raising.next)          # guarded as an rclpy timer of the node is
    assert interrupt.requested()
    interrupt.reset()


def test_a_signal_inside_a_launcher_take_ends_the_run_as_the_signal_does():
    """pybind11's RuntimeError out of a take is Ctrl-C (context down) or a noted SIGTERM."""
    from ftc_ros.launch import interrupted_take
    err = RuntimeError('Unable to convert call argument')
    saved = dict(interrupt._STATE)
    try:
        interrupt._STATE['terminated'] = False
        assert not interrupted_take(err, _Context(True))        # a real error: raised on
        assert interrupted_take(err, _Context(False))           # Ctrl-C
        assert not interrupted_take(ValueError('x'), _Context(False))
        interrupt.note_terminate()
        assert interrupt.terminated() and interrupted_take(err, _Context(True))    # SIGTERM
    finally:
        interrupt._STATE.update(saved)


# a node whose clean-up never ends (the SIGINT that stops it is ignored by then): in a wait
# that SIGTERM's KeyboardInterrupt ends ('python'), or one deaf to it as well ('deaf')
HANGING = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from rclpy.node import Node
    from ftc_ros.nodes.common import create_timer, run_nodes

    marker, deaf = Path(sys.argv[1]), sys.argv[2] == 'deaf'

    class Hangs(Node):
        def __init__(self):
            super().__init__('hangs_at_the_end')
            create_timer(self, 0.01, marker.touch)

        def on_shutdown(self):
            hang_in_on_shutdown()

    def hang_in_on_shutdown():
        while True:
            try:
                time.sleep(0.05)
            except KeyboardInterrupt:
                if not deaf:
                    raise

    raise SystemExit(run_nodes([Hangs], sys.argv[:1]))
""")


@pytest.mark.parametrize('hang, sig, code, how', [
    ('python', signal.SIGINT, 0, 'exited with code 0 on SIGTERM'),
    ('deaf', signal.SIGINT, -signal.SIGKILL, 'SIGKILLed (5 s after SIGTERM)'),
    ('deaf', signal.SIGTERM, -signal.SIGKILL, 'SIGKILLed;'),
])
def test_a_node_that_outlives_its_stop_dumps_its_stacks_then_gets_sigterm_then_sigkill(
        tmp_path, domain_id, hang, sig, code, how):
    """The launcher's stop: signal, time out, SIGUSR1 (stacks), SIGTERM, SIGKILL.

    SIGTERM only after a SIGINT: it ends a wait in Python, and the rest of the clean-up runs.
    """
    from ftc_ros.launch import Graph
    log = tmp_path / 'hanger.log'
    p = start_script(HANGING, tmp_path / 'spinning', log, hang)
    try:
        graph = Graph.__new__(Graph)        # the stop alone, on this one process
        graph.procs, graph.logs, graph.proc_of, graph.hung = \
            {'hanger': p}, {'hanger': log}, {}, {}
        codes = {}
        graph._stop_group(['hanger'], sig, 2.0, codes)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert codes == {'hanger': code}
    said = graph.hung['hanger']
    assert f'hanger did not exit within 2 s of {sig.name}: {how}' in said, said
    # faulthandler's dump: the main thread's stack, innermost first, in the log
    assert 'most recent call first' in said and 'in hang_in_on_shutdown' in said, said
    # and gdb's native stacks, where gdb can attach to a process here (tried on a sleeper)
    if gdb_attaches(tmp_path):
        assert '-- native stacks (gdb; also in hanger.log.native_stacks.txt)' in said, said
        native = (tmp_path / 'hanger.log.native_stacks.txt').read_text()
        assert native.startswith('Thread ') and '#0 ' in native, native


def gdb_attaches(tmp_path) -> bool:
    """Whether :func:`ftc_ros.launch.native_stacks` gets a sleeping process's stacks here."""
    from ftc_ros.launch import native_stacks
    p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])
    try:
        time.sleep(0.2)
        return bool(native_stacks(p.pid, tmp_path / 'sleeper.log'))
    finally:
        p.kill()
        p.wait()


# a node whose timer raises what pybind11 makes of a SIGTERM landing inside a take
TAKE_INTERRUPTED = textwrap.dedent("""
    import sys
    from pathlib import Path
    from rclpy.node import Node
    from ftc_ros.nodes import interrupt
    from ftc_ros.nodes.common import create_timer, run_nodes

    drained = Path(sys.argv[1])

    class Recorder(Node):
        def __init__(self):
            super().__init__('drains_after_a_signal')
            create_timer(self, 0.01, self._take)

        def _take(self):
            interrupt.note_terminate()      # what the SIGTERM handler does first
            raise RuntimeError('Unable to convert call argument')

        def drain(self, executor):
            drained.write_text('drained')

    raise SystemExit(run_nodes([Recorder], sys.argv[:1]))
""")


def test_a_sigterm_inside_a_take_still_drains_the_recorder(tmp_path, domain_id):
    """That RuntimeError ends the node as the signal does: exit 0, after the drain."""
    drained = tmp_path / 'drained'
    proc = subprocess.run([sys.executable, '-c', TAKE_INTERRUPTED, str(drained)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert drained.exists(), proc.stdout + proc.stderr


def test_after_a_sigint_the_clean_up_waits_for_rclpys_shutdown_only_where_one_comes():
    """The SIGINT shutdown comes from rclpy's signal thread: clean-up must not race it."""
    import threading

    class Later(_Context):
        def __init__(self, after_s):
            super().__init__(True)
            threading.Timer(after_s, lambda: setattr(self, '_ok', False)).start()

    saved = dict(interrupt._STATE)
    old = signal.getsignal(signal.SIGINT)
    try:
        interrupt._STATE['terminated'] = False
        signal.signal(signal.SIGINT, signal.default_int_handler)
        # no upper bounds on the times: only the order of events (a loaded machine is slow)
        waited = interrupt.await_sigint_shutdown(Later(0.2), timeout_s=600.0)
        assert waited >= 0.2, waited                            # until the context is down
        assert interrupt.await_sigint_shutdown(_Context(False)) == 0.0     # down already
        assert interrupt.await_sigint_shutdown(_Context(True), 0.05) >= 0.05   # returns
        signal.signal(signal.SIGINT, lambda *_: None)             # the recorder's own handler
        assert interrupt.await_sigint_shutdown(_Context(True)) == 0.0
        signal.signal(signal.SIGINT, signal.default_int_handler)
        interrupt.note_terminate()                                # SIGTERM: no rclpy shutdown
        assert interrupt.await_sigint_shutdown(_Context(True)) == 0.0
    finally:
        signal.signal(signal.SIGINT, old)
        interrupt._STATE.update(saved)
