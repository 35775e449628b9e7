"""Benchmark: the bag recorder (serialized path) and the replay timing.

Prints:

1. ``BagWriter.write_raw`` alone: messages/s for serialized contract messages
   (rclpy's bytes of the Kamali sizes), no DDS.
2. The ``bag_recorder`` node fed over DDS as fast as a reliable KEEP_ALL
   publisher can go (lockstep QoS, so nothing may be dropped): the messages/s
   the recorder sustains (from its receive times) and the missing steps its
   counters found (must be 0).
3. The floor: all six contract topics at 500 Hz with realtime QoS (best effort,
   depth 1) for ``--seconds`` s, published on a wall-clock schedule: missing
   steps per topic (the floor is met when every count is 0).
4. ``bag_player`` at rate 1 on a 500 Hz bag of the contract topics, with a
   recorder subscribed: publish time - recorded time, median / p99 / max.

``--graph`` adds a realtime run of the node graph at 500 Hz (``ftc-ros run
--mode realtime``) and prints the recorder's counters for it (plant/state must
show no gap; controller-side skips show up on actuators/command).
Figures, not asserts: ``python bench/bench_bag.py [--seconds S] [--graph]``.
Set ROS_DOMAIN_ID to run beside other graphs (default 65).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', '65')

from ftc_ros import bag  # noqa: E402


def exe(name: str) -> str:
    """A node executable as `ros2 run ftc_ros NAME` finds it."""
    from ament_index_python import get_package_prefix
    return str(Path(get_package_prefix('ftc_ros')) / 'lib' / 'ftc_ros' / name)


def contract_messages():
    """One rclpy message per contract topic (Kamali sizes: n 3, p 2, N 4), by topic."""
    from ftc_msgs.msg import (ActuatorCommand, ControllerStatus, FailureEvent, PlantState,
                              ReferenceState)
    names = ['u11', 'u12', 'u21', 'u22']
    ps = PlantState(x=[0.1, 0.2, 0.3], y=[0.4, 0.5])
    rs = ReferenceState(r=[1.0, 1.0], y_m=[0.2, 0.3], y_m_dot=[0.0, 0.1])
    cmd = ActuatorCommand(names=names, effort=[0.1, 0.2, 0.3, 0.4])
    app = ActuatorCommand(names=names, effort=[0.1, 0.2, 0.3, 0.4])
    st = ControllerStatus(controller='adaptive', e=[0.01, 0.02], e_norm=0.03,
                          estimate_names=['theta_1', 'theta_2'], estimate_norms=[1.0, 2.0],
                          adapting=True)
    return {'plant/state': ps, 'reference/state': rs, 'actuators/command': cmd,
            'actuators/applied': app, 'controller/status': st,
            'failures/events': FailureEvent(actuator='u12', message='bench')}


def serialized_step(msgs, k: int, dt_ns: int):
    """Serialized messages of step k (the five per-step topics)."""
    from rclpy.serialization import serialize_message
    out = {}
    for topic, m in msgs.items():
        if topic == 'failures/events':
            continue
        m.step = k
        t = k * dt_ns
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(t, 1_000_000_000)
        out[topic] = serialize_message(m)
    return out


def bench_writer(n_steps: int = 40_000) -> None:
    msgs = contract_messages()
    steps = [serialized_step(msgs, k, 2_000_000) for k in range(200)]
    with tempfile.TemporaryDirectory() as tmp:
        w = bag.BagWriter(Path(tmp) / 'w')
        for topic in steps[0]:
            w.add_topic(topic, bag.CONTRACT_TOPICS[topic])
        fq = {t: bag.fq(t) for t in steps[0]}
        t0 = time.perf_counter()
        for k in range(n_steps):
            for topic, data in steps[k % 200].items():
                w.write_raw(fq[topic], k * 2_000_000, data)
        w.close()
        dt = time.perf_counter() - t0
        n = w.message_count
        size = w.mcap_path.stat().st_size
    print(f'1. BagWriter.write_raw: {n} messages in {dt:.2f} s = {n / dt:,.0f} msg/s '
          f'({size / n:.0f} bytes/message on disk, incl. index)')


class Recorder:
    """A bag_recorder process recording the contract topics."""

    def __init__(self, path: Path, mode: str, log: Path):
        self.path = path
        self.log = log
        self.proc = subprocess.Popen(
            [exe('bag_recorder'), '--ros-args', '-p', f'bag.path:={path}',
             '-p', f'graph.mode:={mode}', '-p', 'bag.stamp_time:=false'],
            stdout=open(log, 'w'), stderr=subprocess.STDOUT, start_new_session=True)

    def stop(self) -> dict:
        self.kill()
        return bag.recording_info(bag.read_info(self.path))

    def kill(self) -> None:
        """SIGINT (the recorder drains and closes), SIGKILL if it is still there after 60 s."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


_RECORDERS: list[Recorder] = []


def recorder(path: Path, mode: str, log: Path) -> Recorder:
    """Start a recorder that main() stops whatever happens."""
    rec = Recorder(path, mode, log)
    _RECORDERS.append(rec)
    return rec


def _ros():
    import rclpy
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx)
    node = rclpy.create_node('bench_bag', context=ctx)
    return rclpy, ctx, node


def _publishers(node, qos):
    from ftc_msgs.msg import ActuatorCommand, ControllerStatus, PlantState, ReferenceState
    types = {'plant/state': PlantState, 'reference/state': ReferenceState,
             'actuators/command': ActuatorCommand, 'actuators/applied': ActuatorCommand,
             'controller/status': ControllerStatus}
    return {t: node.create_publisher(c, '/' + t, qos) for t, c in types.items()}


def _wait_matched(pubs, timeout=60.0):
    deadline = time.monotonic() + timeout
    while any(p.get_subscription_count() < 1 for p in pubs.values()):
        if time.monotonic() > deadline:
            raise RuntimeError('the recorder did not subscribe within 60 s')
        time.sleep(0.02)


def _receive_rate(path: Path) -> tuple[int, float]:
    times = [t for _, t, _ in bag.read_messages(path, list(bag.CONTRACT_TOPICS), raw=True)]
    span = (max(times) - min(times)) / 1e9 if len(times) > 1 else 0.0
    return len(times), span


def bench_burst(tmp: Path, n_steps: int) -> None:
    from ftc_ros.nodes.common import control_qos
    msgs = contract_messages()
    steps = [serialized_step(msgs, k, 2_000_000) for k in range(n_steps)]
    rec = recorder(tmp / 'burst', 'lockstep', tmp / 'burst.log')
    rclpy, ctx, node = _ros()
    try:
        pubs = _publishers(node, control_qos('lockstep'))
        _wait_matched(pubs)
        time.sleep(0.5)       # let the recorder's other subscriptions settle (not timed)
        from rclpy._rclpy_pybind11 import RCLError
        blocked = 0
        t0 = time.perf_counter()
        for step in steps:
            for topic, data in step.items():
                while True:
                    try:
                        pubs[topic].publish(data)
                        break
                    except RCLError:      # KEEP_ALL history full: the reader is behind
                        blocked += 1
                        time.sleep(0.001)
        for p in pubs.values():
            p.wait_for_all_acked(rclpy.duration.Duration(seconds=30))
        t_pub = time.perf_counter() - t0
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    info = rec.stop()
    n, span = _receive_rate(tmp / 'burst')
    print(f'2. recorder, reliable KEEP_ALL burst: published {5 * n_steps} messages in '
          f'{t_pub:.2f} s ({5 * n_steps / t_pub:,.0f} msg/s, {blocked} waits on a full '
          f'history); recorder received {n} in '
          f'{span:.2f} s = {n / max(span, 1e-9):,.0f} msg/s; missing steps '
          f'{info.get("missing_steps")}')


def bench_floor(tmp: Path, rate_hz: float, seconds: float) -> bool:
    from ftc_ros.nodes.common import control_qos
    msgs = contract_messages()
    dt_ns = round(1e9 / rate_hz)
    n_steps = int(seconds * rate_hz)
    steps = [serialized_step(msgs, k, dt_ns) for k in range(n_steps)]
    rec = recorder(tmp / f'floor{rate_hz:g}', 'realtime', tmp / 'floor.log')
    rclpy, ctx, node = _ros()
    late = np.zeros(n_steps)
    try:
        pubs = _publishers(node, control_qos('realtime'))
        _wait_matched(pubs)
        time.sleep(0.5)
        t0 = time.monotonic_ns()
        for k, step in enumerate(steps):
            target = t0 + k * dt_ns
            now = time.monotonic_ns()
            if target > now:
                time.sleep((target - now) / 1e9)
            late[k] = (time.monotonic_ns() - target) / 1e3
            for topic, data in step.items():
                pubs[topic].publish(data)
        time.sleep(0.3)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    info = rec.stop()
    miss = {t.lstrip('/'): s['missing_steps'] for t, s in info['steps'].items()}
    got = {t.lstrip('/'): s['messages'] for t, s in info['steps'].items()}
    ok = all(v == 0 for v in miss.values()) and all(v == n_steps for v in got.values())
    print(f'3. floor: 5 per-step contract topics at {rate_hz:g} Hz ({5 * rate_hz:,.0f} msg/s) '
          f'for {seconds:g} s, realtime QoS: recorder got {got}; missing steps {miss} -> '
          f'{"kept up, no gap" if ok else "GAPS"} (publisher schedule error median '
          f'{np.median(late):.0f} us, p99 {np.percentile(late, 99):.0f} us)')
    return ok


def bench_replay(tmp: Path, rate_hz: float, seconds: float) -> None:
    msgs = contract_messages()
    dt_ns = round(1e9 / rate_hz)
    path = tmp / 'replay_src'
    with bag.BagWriter(path) as w:
        for topic, ty in bag.CONTRACT_TOPICS.items():
            w.add_topic(topic, ty, bag.qos_yaml(history='keep_all'))
        for k in range(int(seconds * rate_hz)):
            for topic, data in serialized_step(msgs, k, dt_ns).items():
                w.write_raw(topic, k * dt_ns, data)
    rec = recorder(tmp / 'replay_rec', 'lockstep', tmp / 'replay_rec.log')
    stats = tmp / 'player.json'
    subprocess.run([exe('bag_player'), '--ros-args', '-p', f'bag.path:={path}',
                    '-p', 'bag.wait_for_subscribers:=1', '-p', f'bag.stats_file:={stats}'],
                   check=True, capture_output=True, timeout=300)
    rec.stop()
    st = json.loads(stats.read_text())
    print(f"4. replay at rate 1 of {st['messages']} messages ({rate_hz:g} Hz x 5 topics, "
          f"{seconds:g} s): publish time - recorded time median "
          f"{st['timing_error_median_us']:.0f} us, p99 {st['timing_error_p99_us']:.0f} us, "
          f"max {st['timing_error_max_us']:.0f} us; wall {st['wall_s']:.3f} s for "
          f"{st['bag_span_s']:.3f} s of bag")


def bench_graph(tmp: Path, seconds: float) -> None:
    out = tmp / 'graph'
    cmd = [sys.executable, '-m', 'ftc_ros.cli', 'run', str(ROOT / 'config' / 'kamali2017.yaml'),
           '--mode', 'realtime', '--out', str(out), '--no-baselines', '--force',
           '--domain-id', os.environ['ROS_DOMAIN_ID'], '--set', 'scenario.dt=0.002',
           '--set', f'scenario.duration={seconds}']
    subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    info = bag.recording_info(bag.read_info(out / 'bag'))
    miss = {t.lstrip('/'): s['missing_steps'] for t, s in info['steps'].items()}
    print(f'5. realtime graph run at 500 Hz for {seconds:g} s: recorder missing steps {miss} '
          f"(plant/state is published every tick: a gap there is the recorder's)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seconds', type=float, default=5.0, help='length of the live benches')
    ap.add_argument('--burst-steps', type=int, default=20_000)
    ap.add_argument('--graph', action='store_true', help='also a 500 Hz realtime graph run')
    args = ap.parse_args()
    print(f'bench_bag: ROS_DOMAIN_ID {os.environ["ROS_DOMAIN_ID"]}, {os.cpu_count()} CPUs, '
          f'load {os.getloadavg()[0]:.1f}')
    bench_writer()
    with tempfile.TemporaryDirectory(prefix='bench_bag_') as tmp:
        tmp = Path(tmp)
        try:
            bench_burst(tmp, args.burst_steps)
            bench_floor(tmp, 500.0, args.seconds)
            bench_replay(tmp, 500.0, args.seconds)
            if args.graph:
                bench_graph(tmp, args.seconds)
        finally:
            for rec in _RECORDERS:
                rec.kill()


if __name__ == '__main__':
    main()
