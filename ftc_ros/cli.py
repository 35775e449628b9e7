"""The ``ftc-ros`` command line (design.md, "The command line").

    ftc-ros run SCENARIO.yaml [--mode offline|lockstep|realtime] [--duration S] [--out DIR]
                              [--set KEY=VALUE ...] [--force] [--no-baselines] [--compose]
                              [--foxglove [HOST:]PORT [--foxglove-rate HZ]]
    ftc-ros check SCENARIO.yaml [--set KEY=VALUE ...]
    ftc-ros inject --actuator NAME --mode stuck|lock|float|hardover|loe [--value V] [--at T]
                   [--duration S] [--force]
    ftc-ros clear [--actuator NAME]
    ftc-ros actuators
    ftc-ros replay BAG [--rate R] [--loop] [--topics T ...] [--start-offset S] [--clock]
                       [--wait-for-subscribers N] [--foxglove [HOST:]PORT [--foxglove-rate HZ]]
    ftc-ros report BAG [--out DIR] [--csv] [--scenario FILE]
    ftc-ros bag repair BAG
    ftc-ros bag check-controller BAG [--set KEY=VALUE ...] [--scenario FILE] [--controller KIND]
                                     [--atol A] [--rtol R] [--json FILE]
    ftc-ros campaign run SPEC.yaml --out DIR [--workers N] [--scheduler tcp://HOST:PORT]
                                   [--resume] [--force] [--bags worst:K] [--worst-by METRIC]
    ftc-ros campaign report DIR [--out DIR] [--csv] [--parquet] [--top K] [--pair X Y ...]
    ftc-ros systems                 the registered systems
    ftc-ros demo [--out DIR]        the README's main job

ROS arguments (``--ros-args ...``) are removed before parsing.
"""
from __future__ import annotations

import argparse
import signal
import sys
from typing import List, Optional

from .core.codes import MODE_NAMES
from .nodes import interrupt

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2


def strip_ros_args(argv: List[str]) -> List[str]:
    """Remove ``--ros-args ... [--]`` sections (rclpy.utilities.remove_ros_args when present)."""
    if '--ros-args' not in argv:
        return list(argv)       # (no rclpy import: an offline run never needs it)
    try:
        from rclpy.utilities import remove_ros_args
        return list(remove_ros_args(argv))
    except ImportError:  # pragma: no cover - rclpy is always installed with ftc_ros
        out, skip = [], False
        for a in argv:
            if a == '--ros-args':
                skip = True
            elif skip and a == '--':
                skip = False
            elif not skip:
                out.append(a)
        return out


def _load(path: str, sets: Optional[List[str]]):
    from .scenario import load_scenario
    return load_scenario(path, sets or [])


#: --set keys of the node graph (nodes.common.GRAPH_SCHEMA), not of the scenario
GRAPH_PREFIXES = ('graph.', 'watchdog.')


def _split_graph_sets(sets: Optional[List[str]]):
    """(scenario --set items, graph --set items)."""
    scen, graph = [], []
    for item in sets or []:
        (graph if item.split('=', 1)[0].strip().startswith(GRAPH_PREFIXES) else scen).append(item)
    return scen, graph


def cmd_check(args) -> int:
    """Validate a scenario and the papers' assumptions for it."""
    scn = _load(args.scenario, args.set)
    from .systems import system_of
    rep = system_of(scn).check(scn)
    print(rep.text())
    return EXIT_OK if rep.ok else EXIT_FAILED


def _write_timings(timings: dict) -> None:
    """Write an offline run's phase times to ``FTC_ROS_TIMINGS_FILE`` (for the bench)."""
    import os
    path = os.environ.get('FTC_ROS_TIMINGS_FILE')
    if path:
        import json
        import time
        timings['process'] = time.process_time()
        with open(path, 'w', encoding='utf-8') as fh:
            json.dump(timings, fh)


def _respawn_nodes(args):
    """The --respawn node list (or an exit code after a usage error)."""
    from .launch import RESPAWN_LIMIT, RESPAWNABLE
    if not args.respawn:
        for given, flag in ((args.respawn_limit, 'limit'), (args.respawn_nodes, 'nodes'),
                            (args.respawn_standbys, 'standbys')):
            if given is not None:
                print(f'ftc-ros run: --respawn-{flag}: needs --respawn', file=sys.stderr)
                return EXIT_USAGE
        return []
    if args.mode == 'offline' or args.compose:
        print('ftc-ros run: --respawn: expected --mode lockstep or realtime without --compose '
              "(composed, a crash takes the plant, the run's clock, with it)", file=sys.stderr)
        return EXIT_USAGE
    if args.respawn_limit is not None and args.respawn_limit < 1:
        print(f'ftc-ros run: --respawn-limit: expected at least 1, found {args.respawn_limit}',
              file=sys.stderr)
        return EXIT_USAGE
    limit = args.respawn_limit if args.respawn_limit is not None else RESPAWN_LIMIT
    if args.respawn_standbys is not None and not 0 <= args.respawn_standbys <= limit:
        print(f'ftc-ros run: --respawn-standbys: expected 0 to the restart limit ({limit}), '
              f'found {args.respawn_standbys}', file=sys.stderr)
        return EXIT_USAGE
    if args.respawn_nodes is None:
        return list(RESPAWNABLE)
    names = [n.strip() for n in args.respawn_nodes.split(',') if n.strip()]
    bad = [n for n in names if n not in RESPAWNABLE]
    if bad or not names:
        print(f'ftc-ros run: --respawn-nodes: expected a comma-separated list of '
              f'{", ".join(RESPAWNABLE)}, found {args.respawn_nodes!r}', file=sys.stderr)
        return EXIT_USAGE
    return names


def cmd_run(args) -> int:
    """Run a scenario offline, or through the node graph (lockstep / realtime)."""
    if args.record_every != 1 and args.mode != 'offline':
        print('ftc-ros run: --record-every: expected --mode offline (the live recorder '
              'records every message)', file=sys.stderr)
        return EXIT_USAGE
    if args.record_every < 1:
        print(f'ftc-ros run: --record-every: expected a whole number of steps >= 1, found '
              f'{args.record_every}', file=sys.stderr)
        return EXIT_USAGE
    if args.compose and args.mode == 'offline':
        print('ftc-ros run: --compose: expected --mode lockstep or realtime (offline runs no '
              'nodes)', file=sys.stderr)
        return EXIT_USAGE
    if (bad := check_foxglove_args(args, 'run')) is not None:
        return bad
    respawn = _respawn_nodes(args)
    if isinstance(respawn, int):
        return respawn
    sets, graph_sets = _split_graph_sets(args.set)
    graph_params = None
    if graph_sets:
        if args.mode == 'offline':
            print(f'ftc-ros run: --set {graph_sets[0]}: graph.* and watchdog.* keys need '
                  '--mode lockstep or realtime (offline runs no nodes)', file=sys.stderr)
            return EXIT_USAGE
        from .launch import graph_overrides
        from .params import ParamsError
        try:
            graph_params = graph_overrides(graph_sets, args.mode)
        except ParamsError as exc:
            print(f'ftc-ros run: {exc}', file=sys.stderr)
            return EXIT_USAGE
    scn = _load(args.scenario, sets)
    if graph_params:        # the graph rules that need the scenario (graph.interface, joints)
        from .nodes.common import check_graph_scenario
        check_graph_scenario(graph_params, scn, '--set')
    from .systems import system_of
    rep = system_of(scn).check(scn)
    if not rep.ok:
        print(rep.text(), file=sys.stderr)
        if not args.force:
            print('ftc-ros run: refused: the scenario violates the assumptions above '
                  '(--force runs it anyway)', file=sys.stderr)
            return EXIT_FAILED
    if args.duration is not None:
        scn = scn.with_params({'scenario.duration': float(args.duration)})
    from .paths import prepare_out
    out = prepare_out(args.out, scn.name)
    if args.mode == 'offline':
        from .runner import run_offline_to
        timings: dict = {}
        metrics = run_offline_to(scn, out, baselines=not args.no_baselines, timings=timings,
                                 compression=args.bag_compression or 'zstd',
                                 record_every=args.record_every)
        _write_timings(timings)
    else:
        from .launch import run_graph
        metrics = run_graph(scn, out, mode=args.mode, domain_id=args.domain_id,
                            inject=args.inject_at, baselines=not args.no_baselines,
                            compose=args.compose, graph_params=graph_params,
                            bag_compression=args.bag_compression or 'none',
                            respawn=respawn, respawn_standbys=args.respawn_standbys,
                            **({'respawn_limit': args.respawn_limit}
                               if args.respawn_limit is not None else {}),
                            **foxglove_kwargs(args))
    from .report import summary_text
    print(summary_text(metrics))
    print(f'bag:    {out / "bag"}\nreport: {out / "report"}')
    return EXIT_OK if metrics.get('status') == 'ok' else EXIT_FAILED


#: --foxglove without a value (ftc_ros.foxglove.DEFAULT_ADDRESS; not imported here: start-up)
FOXGLOVE_DEFAULT = '127.0.0.1:8765'


def add_foxglove_args(parser: argparse.ArgumentParser, what: str) -> None:
    """``--foxglove [HOST:]PORT``, ``--foxglove-rate HZ``, ``--foxglove-allow-remote``."""
    parser.add_argument('--foxglove', nargs='?', const=FOXGLOVE_DEFAULT, metavar='[HOST:]PORT',
                        help=f'serve {what} live over the Foxglove WebSocket protocol (default '
                             f'{FOXGLOVE_DEFAULT}; port 0: a free one, printed; loopback '
                             f'unless --foxglove-allow-remote)')
    parser.add_argument('--foxglove-rate', type=float, metavar='HZ',
                        help='live view: at most HZ messages a second per topic (default 50; '
                             '0: no cap; failures and latched topics always)')
    parser.add_argument('--foxglove-allow-remote', action='store_true',
                        help='live view: allow a --foxglove host that is not a loopback '
                             'address')


def check_foxglove_args(args, cmd: str) -> Optional[int]:
    """EXIT_USAGE (message printed) for --foxglove options that cannot be served, else None."""
    fox = getattr(args, 'foxglove', None)
    if fox is None:
        for opt in ('foxglove_rate', 'foxglove_allow_remote'):
            if getattr(args, opt, None) not in (None, False):
                print(f'ftc-ros {cmd}: --{opt.replace("_", "-")}: needs --foxglove',
                      file=sys.stderr)
                return EXIT_USAGE
        return None
    if cmd == 'run' and args.mode == 'offline':
        print('ftc-ros run: --foxglove: an offline run has no live stream (it runs no nodes '
              'and takes a second or two); use --mode lockstep or --mode realtime, or replay '
              'its bag: ftc-ros replay OUT/bag --foxglove', file=sys.stderr)
        return EXIT_USAGE
    from .foxglove import AddressError, check_address
    try:
        check_address(fox, args.foxglove_allow_remote)
    except AddressError as exc:
        print(f'ftc-ros {cmd}: --foxglove {fox}: {exc}', file=sys.stderr)
        return EXIT_USAGE
    rate = args.foxglove_rate
    if rate is not None and not rate >= 0.0:
        print(f'ftc-ros {cmd}: --foxglove-rate: expected messages per second >= 0 (0: no '
              f'cap), found {rate!r}', file=sys.stderr)
        return EXIT_USAGE
    return None


def foxglove_kwargs(args) -> dict:
    """run_graph's / the player's live-view keyword arguments from the options."""
    if getattr(args, 'foxglove', None) is None:
        return {}
    return {'foxglove': args.foxglove,
            'foxglove_rate': 50.0 if args.foxglove_rate is None else float(args.foxglove_rate),
            'foxglove_allow_remote': bool(args.foxglove_allow_remote)}


def cmd_report(args) -> int:
    """Figures and metrics from any bag ftc_ros wrote (offline, lockstep, realtime, replayed)."""
    from .bag import BagError
    from .bag_tools import write_bag_report
    from .report import summary_text
    try:
        metrics, out = write_bag_report(args.bag, args.out, csv=args.csv,
                                        scenario=getattr(args, 'scenario', None))
    except BagError as exc:
        print(f'ftc-ros report: {exc}', file=sys.stderr)
        return EXIT_USAGE
    print(summary_text(metrics))
    rec = metrics.get('recording') or {}
    if rec.get('finalized'):
        print(f"  recording: {sum((rec.get('messages') or {}).values())} messages, "
              f"{rec.get('missing_steps', 0)} steps missing in the step counters")
    print(f'report: {out}')
    return EXIT_OK


def cmd_demo(args) -> int:
    """The README's main job: the default system's demo through the node graph."""
    from .launch import demo
    return demo(args.out)


def cmd_systems(args) -> int:
    """The registered systems: name, where it comes from, title."""
    from . import systems
    for name, value in systems.registered().items():
        try:
            title = systems.system_named(name).title
        except Exception as exc:  # noqa: BLE001 - a broken plug-in is listed, not fatal
            title = f'cannot be loaded: {type(exc).__name__}: {exc}'
        origin = 'built-in' if name in systems.BUILTIN else 'plug-in'
        print(f'{name:20s} {origin:9s} {value:45s} {title}')
    return EXIT_OK


def _graph_cmd(name: str):
    def run(args) -> int:
        from . import service_client
        return getattr(service_client, f'cmd_{name}')(args)
    return run


def _bag_cmd(name: str):
    def run(args) -> int:
        from . import bag_tools
        return getattr(bag_tools, f'cmd_{name}')(args)
    return run


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``ftc-ros``."""
    p = argparse.ArgumentParser(prog='ftc-ros', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest='command', required=True)

    r = sub.add_parser('run', help='run a scenario and write bag + report')
    r.add_argument('scenario')
    r.add_argument('--mode', choices=['offline', 'lockstep', 'realtime'], default='offline')
    r.add_argument('--duration', type=float)
    r.add_argument('--out')
    r.add_argument('--set', action='append', metavar='KEY=VALUE', default=[])
    r.add_argument('--force', action='store_true', help='run even if assumptions fail')
    r.add_argument('--no-baselines', action='store_true', help='skip the baseline runs')
    r.add_argument('--bag-compression', choices=['none', 'zstd'], default=None,
                   help="the bag's chunk compression (default: zstd offline, about 3.5x "
                        'smaller; none in the graph modes, as ros2 bag record, so the '
                        "recorder's CPU stays with the loop)")
    r.add_argument('--record-every', type=int, default=1, metavar='N',
                   help='offline: record every N-th step in the bag (and every failure), so '
                        "a long run's bag stays small; the report uses every step")
    r.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID for the graph (default: own)')
    r.add_argument('--inject-at', type=float, action='append', metavar='T',
                   help="graph modes: send the schedule's failure at T through the service")
    r.add_argument('--compose', action='store_true',
                   help='graph modes: the five nodes in one process (graph_container), '
                        'messages between them in-process')
    r.add_argument('--respawn', action='store_true',
                   help='graph modes, five processes: restart a node that dies, from its last '
                        'checkpoint (failure_injector, adaptive_controller, reference_model)')
    r.add_argument('--respawn-nodes', metavar='A,B', default=None,
                   help='--respawn: only these nodes (comma-separated)')
    r.add_argument('--respawn-limit', type=int, default=None, metavar='N',
                   help='--respawn: the most restarts of one node (default 5)')
    r.add_argument('--respawn-standbys', type=int, default=None, metavar='N',
                   help='--respawn: hot standbys of each node, made before the start '
                        '(default 2; realtime: none made later, a restart beyond them is a '
                        'new process)')
    add_foxglove_args(r, "the run's topics (graph modes; served by the recorder)")
    r.set_defaults(func=cmd_run)

    c = sub.add_parser('check', help="validate a scenario and the papers' assumptions")
    c.add_argument('scenario')
    c.add_argument('--set', action='append', metavar='KEY=VALUE', default=[])
    c.set_defaults(func=cmd_check)

    i = sub.add_parser('inject', help='inject an actuator or sensor failure through the '
                                      'injector service')
    target = i.add_mutually_exclusive_group(required=True)
    target.add_argument('--actuator', help='the actuator that fails')
    target.add_argument('--sensor', help='the measured signal that fails (y1, ... or x, ...)')
    i.add_argument('--mode', required=True, choices=[*MODE_NAMES[1:], MODE_NAMES[0]])
    i.add_argument('--value', type=float, default=None,
                   help="the mode's parameter (stuck value, factor, tau, rate, bias, drift "
                        "per s, scale, noise sd, garbage min, delay or sample period in steps)")
    i.add_argument('--value2', type=float, default=0.0, help='garbage: the upper bound')
    i.add_argument('--inner', default=None, choices=MODE_NAMES[1:],
                   help='--mode intermittent: the mode switched on and off')
    i.add_argument('--period', type=float, default=0.0, help='intermittent: period (s)')
    i.add_argument('--duty', type=float, default=0.0, help='intermittent: on share, (0, 1]')
    i.add_argument('--random', action='store_true',
                   help='intermittent: each period on with probability duty (seeded)')
    i.add_argument('--seed', type=int, default=0,
                   help="random draws' seed (0: the scenario's faults.seed)")
    i.add_argument('--at', type=float, help='simulated time (default: now)')
    i.add_argument('--duration', type=float, default=0.0)
    i.add_argument('--force', action='store_true')
    i.add_argument('--node', default='/failure_injector')
    i.add_argument('--timeout', type=float, default=10.0)
    i.set_defaults(func=_graph_cmd('inject'))

    cl = sub.add_parser('clear', help='repair actuators')
    cl.add_argument('--actuator', default='')
    cl.add_argument('--node', default='/failure_injector')
    cl.add_argument('--timeout', type=float, default=10.0)
    cl.set_defaults(func=_graph_cmd('clear'))

    a = sub.add_parser('actuators', help="list the injector's actuators and modes")
    a.add_argument('--node', default='/failure_injector')
    a.add_argument('--timeout', type=float, default=10.0)
    a.set_defaults(func=_graph_cmd('actuators'))

    rp = sub.add_parser('replay', help='re-publish a bag')
    rp.add_argument('bag')
    rp.add_argument('--rate', type=float, default=1.0)
    rp.add_argument('--loop', action='store_true')
    rp.add_argument('--topics', nargs='+')
    rp.add_argument('--start-offset', type=float, default=0.0)
    rp.add_argument('--clock', action='store_true', help='publish /clock from the bag time')
    rp.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                    help='start once every played contract topic has N subscribers (at most '
                         '30 s)')
    add_foxglove_args(rp, 'the played topics')
    rp.set_defaults(func=_bag_cmd('replay'))

    rep = sub.add_parser('report', help='figures and metrics from a bag')
    rep.add_argument('bag')
    rep.add_argument('--out', help='report directory (new or empty; default report/ beside '
                                   'the bag)')
    rep.add_argument('--csv', action='store_true', help='also write series.csv')
    rep.add_argument('--scenario', help='scenario file, for a bag that records none')
    rep.set_defaults(func=cmd_report)

    b = sub.add_parser('bag', help='bag tools')
    bsub = b.add_subparsers(dest='bag_command', required=True)
    br = bsub.add_parser('repair', help='rebuild metadata.yaml and the index after a crash')
    br.add_argument('bag')
    br.set_defaults(func=_bag_cmd('repair'))
    bc = bsub.add_parser(
        'check-controller', help='controller in the loop: run a (changed) controller on the '
        "bag's recorded states and compare its commands with the recorded ones",
        description="Feed the bag's recorded plant/state and reference/state, step by step, "
        'into the controller of the scenario the bag records (with --set applied, or the '
        '--scenario file) and compare each command with the recorded actuators/command. '
        'Prints the first step where they differ and the largest difference; exit 0 when '
        'all agree (bit for bit unless --atol/--rtol), 1 when they differ. The regression '
        'check after editing a controller.')
    bc.add_argument('bag')
    bc.add_argument('--set', action='append', metavar='KEY=VALUE', default=[],
                    help='change a scenario parameter (e.g. controller.gamma=[100.0, 20.0])')
    bc.add_argument('--scenario', help='use this scenario file instead of the recorded one')
    bc.add_argument('--controller', help="controller kind instead of the scenario's "
                                         '(adaptive, frozen, fixed, ...)')
    bc.add_argument('--atol', type=float, default=0.0, help='absolute tolerance')
    bc.add_argument('--rtol', type=float, default=0.0, help='relative tolerance')
    bc.add_argument('--json', metavar='FILE', help='also write the result as JSON')
    bc.set_defaults(func=_bag_cmd('check_controller'))

    sy = sub.add_parser('systems', help='list the registered systems (built-in and plug-ins)')
    sy.set_defaults(func=cmd_systems)

    cp = sub.add_parser('campaign', help='failure campaigns: many scenarios, one database')
    csub = cp.add_subparsers(dest='campaign_command', required=True)
    cr = csub.add_parser('run', help='run every case of a campaign spec (docs/campaigns.md)')
    cr.add_argument('spec', help='the campaign spec (YAML)')
    cr.add_argument('--out', required=True, help='the campaign directory (campaign.sqlite)')
    cr.add_argument('--workers', type=int, help='local worker processes (default: every CPU '
                    'this process may use)')
    cr.add_argument('--scheduler', metavar='tcp://HOST:PORT',
                    help='run on this Dask distributed scheduler instead')
    cr.add_argument('--resume', action='store_true', help='run only the cases without a row')
    cr.add_argument('--force', action='store_true',
                    help="run the cases the checker refuses (recorded as 'forced')")
    cr.add_argument('--bags', metavar='worst:K', help='bag + report of the K worst cases')
    cr.add_argument('--worst-by', default='peak_error', metavar='METRIC',
                    help='rank the worst cases by this column (after the diverged ones)')
    cr.set_defaults(func=_campaign_cmd('main_run'))
    cq = csub.add_parser('report', help="a campaign's figures, worst cases and summary")
    cq.add_argument('dir', help='the campaign directory')
    cq.add_argument('--out', help='where (default DIR/report)')
    cq.add_argument('--csv', action='store_true', help='also cases.csv')
    cq.add_argument('--parquet', action='store_true', help='also cases.parquet (pyarrow)')
    cq.add_argument('--worst-by', default='peak_error', metavar='METRIC')
    cq.add_argument('--top', type=int, default=10, help='worst cases listed')
    cq.add_argument('--pair', nargs=2, action='append', metavar=('X', 'Y'),
                    help='heat maps of these two axes (repeatable; default: every pair, '
                         'at most 6)')
    cq.set_defaults(func=_campaign_cmd('main_report'))

    d = sub.add_parser('demo', help="the README's main job")
    d.add_argument('--out')
    d.set_defaults(func=cmd_demo)
    return p


def _campaign_cmd(name: str):
    def run(args) -> int:
        from .campaign import run as campaign_run
        return getattr(campaign_run, name)(args)
    return run


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of ``ftc-ros``."""
    argv = strip_ros_args(list(sys.argv if argv is None else ['ftc-ros'] + list(argv)))[1:]
    args = build_parser().parse_args(argv)
    from .params import ParamsError
    from .scenario import ScenarioError
    from .systems import UnknownSystem

    def _term(signum, frame):  # noqa: ARG001 - signal handler signature
        interrupt.note_terminate()      # (a take it lands in: ftc_ros.launch.interrupted_take)
        raise KeyboardInterrupt

    # SIGTERM ends a run like Ctrl-C: the graph is stopped and the bag finalized
    signal.signal(signal.SIGTERM, _term)
    try:
        return int(args.func(args) or 0)
    except (ParamsError, ScenarioError, UnknownSystem, FileNotFoundError, FileExistsError) as exc:
        print(f'ftc-ros {args.command}: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())

