"""Benchmark: the bag recorder (serialized path) and the replay timing.

Prints:

1. The live recorder's writer, in one process, no DDS: the hand-framed
   ``BagWriter.write_raw`` against ``LiveBagWriter.write_raw`` (built on
   ``mcap.writer.Writer``, 32 KiB chunks, ``flush()`` every 15 000 messages =
   every 0.5 s at 30 000 msg/s, as the recorder's ``bag.flush_period``) and
   bare ``mcap.writer.Writer.add_message``, for the serialized contract
   messages (rclpy's bytes, 93-133 bytes, prepared in advance): sustained
   msg/s and us per message flat out (best of 3 runs), then paced at 30 000 msg/s for 2 s
   (achieved rate, worst lag behind the schedule, CPU share), and whether
   each holds 30 000 msg/s with a margin of 2 (the recorder's rclpy callbacks
   need the rest of the core).
1b. Reading the contract topics of a 20 000-step bag: rosbags (``AnyReader``
   + ``deserialize_cdr``, what :func:`ftc_ros.bag.read_messages` does) against
   the column reader (:func:`ftc_ros.bag.contract_columns`: MCAP scan + numpy
   decode), us per message; and ``write_result``'s bulk path in msg/s.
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
``--offline`` prints 1 and 1b only (no ROS graph).
Figures, not asserts: ``python bench/bench_bag.py [--seconds S] [--graph] [--offline]``.
Set ROS_DOMAIN_ID to run beside other graphs (default 65).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import shutil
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


RATE = 30_000           # msg/s the live recorder must hold in one process
MARGIN = 2.0            # flat-out rate / RATE needed: the rclpy callbacks share the core
FLUSH_EVERY = 15_000    # messages between flush() calls: bag.flush_period 0.5 s at RATE


class _BareMcap:
    """mcap.writer.Writer on its own (no rosbag2 bookkeeping), for reference."""

    def __init__(self, path: Path):
        from mcap.writer import CompressionType, Writer
        path.mkdir()
        self._f = open(path / 'bare.mcap', 'wb')
        self.w = Writer(self._f, chunk_size=32768, compression=CompressionType.NONE)
        self.w.start('ros2', 'bench')
        self.cids: dict[str, int] = {}
        self.message_count = 0

    def add_topic(self, topic: str, msgtype: str) -> None:
        sid = self.w.register_schema(msgtype, 'ros2msg', bag.msgdef_text(msgtype).encode())
        self.cids[bag.fq(topic)] = self.w.register_channel(bag.fq(topic), 'cdr', sid)

    def write_raw(self, topic: str, t: int, data: bytes) -> None:
        self.w.add_message(self.cids[topic], t, data, t)
        self.message_count += 1

    def flush(self) -> None:
        self.w.flush()

    def close(self) -> None:
        self.w.finish()
        self._f.close()


def _writer_run(make, steps, n_messages: int, paced_s: float = 0.0) -> dict:
    """Write n_messages (or RATE msg/s for paced_s s) with one writer; figures."""
    with tempfile.TemporaryDirectory() as tmp:
        w = make(Path(tmp) / 'w')
        for topic in steps[0]:
            w.add_topic(topic, bag.CONTRACT_TOPICS[topic])
        items = [(bag.fq(t), d) for step in steps for t, d in step.items()]
        n = int(paced_s * RATE) if paced_s else n_messages
        lag = 0.0
        c0 = time.process_time()
        t0 = time.perf_counter()
        per_ms = RATE // 1000
        for i in range(n):
            topic, data = items[i % len(items)]
            w.write_raw(topic, (i // 5) * 2_000_000, data)
            if i % FLUSH_EVERY == FLUSH_EVERY - 1:
                w.flush()
            if paced_s and i % per_ms == per_ms - 1:     # 30 messages per ms of schedule
                due = t0 + (i + 1) / RATE
                now = time.perf_counter()
                if now < due:
                    time.sleep(due - now)
                else:
                    lag = max(lag, now - due)
        t_write = time.perf_counter() - t0
        w.close()
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
    return {'n': n, 'rate': n / t_write, 'us': 1e6 * t_write / n, 'wall': wall,
            'lag_ms': 1e3 * lag, 'cpu_share': cpu / wall}


def bench_writer() -> None:
    """1: the hand-framed BagWriter against mcap.writer.Writer for the live recorder."""
    msgs = contract_messages()
    steps = [serialized_step(msgs, k, 2_000_000) for k in range(200)]
    sizes = sorted({len(d) for d in steps[0].values()})
    print(f'1. live writer, one process, contract messages of {sizes[0]}-{sizes[-1]} bytes, '
          f'flush() every {FLUSH_EVERY} messages:')
    writers = {'BagWriter (hand-framed)': bag.BagWriter,
               'LiveBagWriter (mcap.writer.Writer)': bag.LiveBagWriter,
               'mcap.writer.Writer alone': _BareMcap}
    for name, make in writers.items():
        _writer_run(make, steps, 20_000)                         # warm up
        # best of 3: the machine is shared, the fastest run is the writer's own cost
        flat = max((_writer_run(make, steps, 150_000) for _ in range(3)),
                   key=lambda r: r['rate'])
        paced = _writer_run(make, steps, 0, paced_s=2.0)
        holds = flat['rate'] >= MARGIN * RATE and paced['rate'] >= 0.99 * RATE
        print(f'   {name:36s} flat out {flat["rate"]:9,.0f} msg/s ({flat["us"]:5.2f} us/msg, '
              f'{RATE * flat["us"] / 1e4:4.1f} % of a core at {RATE:,} msg/s); paced at '
              f'{RATE:,}: {paced["rate"]:,.0f} msg/s, worst lag {paced["lag_ms"]:.1f} ms, '
              f'CPU {paced["cpu_share"]:.0%} -> '
              f'{"holds" if holds else "does NOT hold"} {RATE:,} msg/s with margin {MARGIN:g}')


def bench_decode(n_steps: int = 20_000) -> None:
    """1b: rosbags' per-message decoding against the column reader; write_result's rate."""
    from rosbags.highlevel import AnyReader
    res = _synthetic_result(n_steps)
    with tempfile.TemporaryDirectory() as tmp:
        bag.typestore()
        t0 = time.perf_counter()
        path = bag.write_result(res, Path(tmp) / 'dec')
        t_write = time.perf_counter() - t0
        n_all = bag.read_info(path)['message_count']
        topics = ['/' + t for t in bag.CONTRACT_TOPICS]
        t0 = time.perf_counter()
        n = 0
        with AnyReader([path], default_typestore=bag.typestore()) as reader:
            conns = [c for c in reader.connections if c.topic in topics]
            for conn, _, raw in reader.messages(connections=conns):
                reader.typestore.deserialize_cdr(raw, conn.msgtype)
                n += 1
        t_rosbags = time.perf_counter() - t0
        t0 = time.perf_counter()
        m = sum(len(c['step']) if c else len(msgs)
                for c, _, msgs in bag.contract_columns(path).values())
        t_cols = time.perf_counter() - t0
        t0 = time.perf_counter()
        bag.read_result(path)
        t_result = time.perf_counter() - t0
    print(f'1b. write_result (numpy bulk path): {n_all} messages in {t_write:.2f} s = '
          f'{n_all / t_write:,.0f} msg/s')
    print(f'    decode {n} contract messages: rosbags AnyReader + deserialize_cdr '
          f'{1e6 * t_rosbags / n:.1f} us/msg ({t_rosbags:.2f} s); column reader '
          f'(scan + numpy) {1e6 * t_cols / m:.2f} us/msg ({t_cols:.2f} s), '
          f'{t_rosbags / t_cols:.0f} x faster; read_result (all of it) {t_result:.2f} s')


def bench_bulk(n_steps: int = 400_000) -> None:
    """1c: write_result at the paper's size (400 000 steps, 2 million messages), best of 3."""
    res = _synthetic_result(n_steps)
    with tempfile.TemporaryDirectory() as tmp:
        bag.write_result(_synthetic_result(1000), Path(tmp) / 'warm')    # compile, caches
        for comp, threads in ((None, 0), ('zstd', 0), ('zstd', None)):
            best = math.inf
            for i in range(3):
                path = Path(tmp) / f'{comp}{threads}_{i}'
                t0 = time.perf_counter()
                bag.write_result(res, path, compression=comp, compress_threads=threads)
                best = min(best, time.perf_counter() - t0)
                n_all = bag.read_info(path)['message_count']
                size = sum(f.stat().st_size for f in path.iterdir())
                shutil.rmtree(path)
            how = 'uncompressed' if comp is None else (
                'zstd inline' if threads == 0 else 'zstd, compression threads (default)')
            print(f'1c. write_result, {n_steps} steps, {how}: {n_all:,} messages in {best:.2f} s '
                  f'= {n_all / best / 1e6:.1f} million msg/s ({size / 2**20:.0f} MiB; floor 5 '
                  f'million msg/s)')


def _synthetic_result(k_steps: int):
    """A RunResult of Kamali sizes (n 3, M 2, N 4, P 2) with random series."""
    from ftc_ros.core.result import RunResult
    rng = np.random.default_rng(1)
    dt = 1e-3
    t = np.arange(k_steps) * dt
    y, y_m = rng.normal(size=(k_steps, 2)), rng.normal(size=(k_steps, 2))
    return RunResult(
        scenario='bench', system='bench', controller='adaptive', dt=dt, t=t,
        x=rng.normal(size=(k_steps, 3)), y=y, r=rng.normal(size=(k_steps, 2)), y_m=y_m,
        e=y - y_m, v=rng.normal(size=(k_steps, 4)), u=rng.normal(size=(k_steps, 4)),
        estimate_norms=np.abs(rng.normal(size=(k_steps, 2))),
        estimate_names=['theta_1', 'theta_2'], actuator_names=['u1', 'u2', 'u3', 'u4'],
        output_names=['y1', 'y2'], state_names=['x1', 'x2', 'x3'], mode='offline')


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
    ap.add_argument('--offline', action='store_true', help='only 1 and 1b (no ROS graph)')
    args = ap.parse_args()
    print(f'bench_bag: ROS_DOMAIN_ID {os.environ["ROS_DOMAIN_ID"]}, {os.cpu_count()} CPUs, '
          f'load {os.getloadavg()[0]:.1f}')
    bench_writer()
    bench_decode()
    bench_bulk()
    if args.offline:
        return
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
