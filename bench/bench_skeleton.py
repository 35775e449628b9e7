"""The five-process graph's messages alone: CPU per step with no control work (prints figures).

    python bench/bench_skeleton.py [--rate HZ] [--seconds S] [--typed | --typed-take | --all]
                                   [--repeat N]

Five processes, one per node of the realtime graph, exchange each step the messages the
graph exchanges, on the same topics, with the same types and QoS, and do nothing else:

* ``reference``: a loop at ``--rate`` (200 Hz) publishes reference/state;
* ``plant``: a loop at ``--rate`` publishes plant/state and sensors/measured; it subscribes
  actuators/applied;
* ``controller``: on sensors/measured it publishes actuators/command and
  controller/status (it also subscribes reference/state);
* ``injector``: on actuators/command it publishes actuators/applied;
* ``recorder``: takes the six topics every 20 ms (polled subscriptions, as the bag
  recorder does) and writes nothing.

Messages are built once and sent as the project's CDR bytes (:mod:`ftc_ros.bag.encode`),
subscriptions are raw (``--typed``: typed subscriptions and rclpy's messages, as rclpy
nodes do by default; ``--typed-take``: bytes published, typed subscriptions, as the
project's nodes did before :mod:`ftc_ros.bag.decode`; ``--all``: the three in turn; the
nodes now publish bytes and decode raw takes, the default here). Each process spins an
EventsExecutor with the same loop as the nodes (``spin_once`` up to the next tick). So
the CPU per step here (all five summed, from ``/proc/PID/stat`` over the window after 3
s of settling) is what rclpy, Fast DDS and the kernel take to carry one step of the
graph on this machine: no node of this design can cost less. Compare with
``bench/bench_graph.py``'s figure of the same hour (printed with the idle tick of a bare
Python loop and the steal share, which move it).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / 'bench'):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

ROLES = ('reference', 'plant', 'controller', 'injector', 'recorder')


def _role(role: str, rate: float, seconds: float, typed: bool, typed_take: bool) -> int:
    """One process of the skeleton (run by main in a subprocess)."""
    import rclpy
    from ftc_msgs.msg import (ActuatorCommand, ControllerStatus, MeasuredState, PlantState,
                              ReferenceState)
    from rclpy.experimental import EventsExecutor

    from ftc_ros.bag.encode import encoder_for
    from ftc_ros.nodes.common import control_qos, reference_qos
    from ftc_ros.nodes.polled import PolledSubscriptions

    rclpy.init()
    node = rclpy.create_node(f'skeleton_{role}')
    qos = control_qos('realtime')
    n = 4

    def msg(cls, **fields):
        m = cls(**fields)
        return m if typed else encoder_for(cls)(m)

    def pub(cls, topic):
        return node.create_publisher(cls, topic, qos)

    def sub(cls, topic, cb, q=qos):
        node.create_subscription(cls, topic, cb, q, raw=not (typed or typed_take))

    ticks = []
    if role == 'reference':
        p = pub(ReferenceState, 'reference/state')
        m = msg(ReferenceState, r=[1.0] * 2, y_m=[0.5] * 2, y_m_dot=[0.1] * 2,
                y_m_ddot=[0.0] * 2)
        ticks.append(lambda: p.publish(m))
    elif role == 'plant':
        ps, pm = pub(PlantState, 'plant/state'), pub(MeasuredState, 'sensors/measured')
        m1 = msg(PlantState, x=[0.1] * n, y=[0.2] * 2, y_dot=[0.0] * 2, u=[0.0] * n)
        m2 = msg(MeasuredState, x=[0.1] * n, y=[0.2] * 2, y_dot=[0.0] * 2, valid=[True] * 2)
        sub(ActuatorCommand, 'actuators/applied', lambda _m: None)

        def tick():
            ps.publish(m1)
            pm.publish(m2)
        ticks.append(tick)
    elif role == 'controller':
        pc, pst = pub(ActuatorCommand, 'actuators/command'), pub(ControllerStatus,
                                                                  'controller/status')
        m1 = msg(ActuatorCommand, names=['u11', 'u12', 'u21', 'u22'], effort=[1.0] * n)
        m2 = msg(ControllerStatus, controller='kamali', e=[0.01] * 2, e_norm=0.01,
                 estimate_names=['K1', 'K2', 'K3'], estimate_norms=[1.0] * 3, adapting=True)

        def on_state(_m):
            pc.publish(m1)
            pst.publish(m2)
        sub(MeasuredState, 'sensors/measured', on_state)
        sub(ReferenceState, 'reference/state', lambda _m: None, reference_qos(2))
    elif role == 'injector':
        pa = pub(ActuatorCommand, 'actuators/applied')
        m1 = msg(ActuatorCommand, names=['u11', 'u12', 'u21', 'u22'], effort=[1.0] * n)
        sub(ActuatorCommand, 'actuators/command', lambda _m: pa.publish(m1))
    else:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        polled = PolledSubscriptions(node)
        rq = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
        for cls, topic in ((ReferenceState, 'reference/state'), (PlantState, 'plant/state'),
                           (MeasuredState, 'sensors/measured'),
                           (ActuatorCommand, 'actuators/command'),
                           (ControllerStatus, 'controller/status'),
                           (ActuatorCommand, 'actuators/applied')):
            polled.add(cls, topic, rq, lambda _d, _t: None)
        rate, ticks = 50.0, [polled.take_all]       # every 20 ms
    ex = EventsExecutor()
    ex.add_node(node)
    print('ready', flush=True)
    period = 1.0 / rate
    t_next = time.monotonic() + 2.0                 # discovery first
    t_end = t_next + seconds
    while True:
        now = time.monotonic()
        if now >= t_end:
            break
        if now >= t_next:
            for t in ticks:
                t()
            t_next += period
            if t_next <= now:
                t_next = now + period
        ex.spin_once(timeout_sec=max(0.0, min(t_next, t_end) - time.monotonic()))
    node.destroy_node()
    rclpy.shutdown()
    return 0


def run_once(rate: float, seconds: float, typed: bool, typed_take: bool = False) -> float:
    """CPU per step in ms of the five skeleton processes, summed (the window after settling)."""
    from bench_graph import cpu_counters, idle_tick_us, proc_cpu, steal_share
    env = dict(os.environ, ROS_DOMAIN_ID=str(150 + os.getpid() % 80),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    tick = idle_tick_us()
    procs = [subprocess.Popen([sys.executable, __file__, '--role', r, '--rate', str(rate),
                               '--seconds', str(seconds + 6)] + (['--typed'] if typed else [])
                              + (['--typed-take'] if typed_take else []),
                              env=env, stdout=subprocess.PIPE, text=True) for r in ROLES]
    try:
        for p in procs:
            p.stdout.readline()
        time.sleep(2.0 + 3.0)                     # the processes' discovery wait, then settling
        c0, t0 = [proc_cpu(p.pid) for p in procs], time.monotonic()
        s0 = cpu_counters()
        time.sleep(seconds)
        c1, t1 = [proc_cpu(p.pid) for p in procs], time.monotonic()
        steal = steal_share(s0, cpu_counters())
    finally:
        for p in procs:
            p.wait(timeout=seconds + 30)
    steps = (t1 - t0) * rate
    per = [1e3 * (b - a) / steps for a, b in zip(c0, c1)]
    kind = 'typed' if typed else 'bytes, typed takes' if typed_take else 'bytes'
    print(f'skeleton {kind} {rate:g} Hz: CPU per step '
          f'{sum(per):.2f} ms (' + ', '.join(f'{r} {v:.2f}' for r, v in zip(ROLES, per))
          + f'); idle tick of a bare Python loop {tick:.0f} us; steal {steal:.1%}')
    return sum(per)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rate', type=float, default=200.0)
    ap.add_argument('--seconds', type=float, default=15.0, help='measured window (s)')
    ap.add_argument('--typed', action='store_true', help='rclpy messages, typed subscriptions')
    ap.add_argument('--typed-take', action='store_true',
                    help='bytes published, typed subscriptions (the nodes today)')
    ap.add_argument('--all', action='store_true', help='bytes, bytes with typed takes, typed, '
                    'in turn')
    ap.add_argument('--repeat', type=int, default=1)
    ap.add_argument('--role', choices=ROLES, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role:
        return _role(args.role, args.rate, args.seconds, args.typed, args.typed_take)
    kinds = [(False, False), (False, True), (True, False)] if args.all else \
        [(args.typed, args.typed_take)]
    for _ in range(args.repeat):
        for typed, typed_take in kinds:
            run_once(args.rate, args.seconds, typed, typed_take)
    return 0


if __name__ == '__main__':
    sys.exit(main())
