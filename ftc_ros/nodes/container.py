"""graph_container: several ftc_ros nodes in one process and one executor (composition).

``ros2 run ftc_ros graph_container [--nodes plant_sim,failure_injector,...] --ros-args
--params-file SCENARIO.yaml`` runs the named nodes (default: plant_sim,
failure_injector, adaptive_controller, reference_model) as separate rclpy
Nodes, each with its own name, parameters, services and diagnostics, spun by
one EventsExecutor. Between them messages are delivered in-process
(:mod:`ftc_ros.nodes.intra`; ``--no-intra``: through the middleware); a
message goes to the middleware too whenever a subscriber in another process
(``ros2 topic echo``, RViz) is matched, so other processes see what they saw
before; what composition saves is the middleware hand-overs, process hops and
wake-ups of a step.

rcl applies a plain ``-p name:=value`` to every node of the process; to set
one node's parameter, prefix its name: ``-p plant_sim:graph.timing_file:=t.json``.
Remappings likewise: ``-r adaptive_controller:plant/state:=other/state``.
The bag recorder may be composed too (``--nodes ...,bag_recorder``; ``ftc-ros
run --compose`` puts it last, so on SIGINT/SIGTERM it drains and closes the
bag after the other nodes have stopped).
"""
from __future__ import annotations

import sys
from typing import Callable, Dict, List, Optional

#: the nodes graph_container can run: name -> (module, class)
COMPOSABLE: Dict[str, tuple] = {
    'plant_sim': ('plant_sim', 'PlantSim'),
    'failure_injector': ('failure_injector', 'FailureInjector'),
    'adaptive_controller': ('adaptive_controller', 'AdaptiveController'),
    'reference_model': ('reference_model', 'ReferenceModelNode'),
    'bag_recorder': ('bag_recorder', 'BagRecorder'),
}
#: what runs when --nodes is not given
DEFAULT_NODES = ['plant_sim', 'failure_injector', 'adaptive_controller', 'reference_model']


def parse_nodes(argv: List[str]) -> tuple:
    """(node names, in-process delivery on?, the remaining argv) from the options.

    ``--nodes a,b,c`` and ``--no-intra``, before ``--ros-args``.
    """
    out, names, intra = [], None, True
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == '--ros-args':
            out.extend(argv[i:])
            break
        if a == '--nodes' and i + 1 < len(argv):
            names = argv[i + 1]
            i += 2
            continue
        if a == '--no-intra':
            intra = False
            i += 1
            continue
        if a.startswith('--nodes='):
            names = a.split('=', 1)[1]
            i += 1
            continue
        out.append(a)
        i += 1
    chosen = DEFAULT_NODES if names is None else [n.strip() for n in names.split(',') if n.strip()]
    bad = [n for n in chosen if n not in COMPOSABLE]
    if bad or not chosen:
        raise ValueError(f'--nodes: expected a comma-separated list of '
                         f'{", ".join(COMPOSABLE)}, found {names!r}')
    if len(set(chosen)) != len(chosen):
        raise ValueError(f'--nodes: each node at most once, found {names!r}')
    return chosen, intra, out


def factory(name: str) -> Callable:
    """The node class of a composable node."""
    import importlib
    mod, cls = COMPOSABLE[name]
    return getattr(importlib.import_module(f'ftc_ros.nodes.{mod}'), cls)


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point (`ros2 run ftc_ros graph_container`)."""
    from .common import run_nodes
    args = list(sys.argv if argv is None else argv)
    try:
        names, intra, rest = parse_nodes(args)
    except ValueError as exc:
        print(f'graph_container: {exc}', file=sys.stderr)
        return 2
    return run_nodes([factory(n) for n in names], rest, doc=__doc__,
                     usage='graph_container [--nodes a,b,c] [--no-intra]',
                     intra_process=intra)


if __name__ == '__main__':
    raise SystemExit(main())
