"""Offline runs of any system, written out like graph runs: a rosbag2/MCAP bag and a report."""
from __future__ import annotations

from pathlib import Path
from typing import Dict

from .core.result import RunResult


def run_offline_any(scn, kind=None, duration=None) -> RunResult:
    """Offline run of a scenario of any registered system (its engine)."""
    from .systems import system_of
    return system_of(scn).run_offline(scn, kind=kind, duration=duration)


def run_baselines(scn) -> Dict[str, RunResult]:
    """The scenario's configured baselines (``report.baselines``), run offline, by label."""
    from .systems import system_of
    labels = system_of(scn).baselines
    out = {}
    for kind in getattr(scn, 'baselines', []) or []:
        out[labels.get(kind, kind)] = run_offline_any(scn, kind=kind)
    return out


def variant_scenarios(scn) -> Dict[str, object]:
    """The scenarios of ``report.variants`` by label, each built (and so checked) in full."""
    from .scenario import parse_variants
    from .systems import system_of
    out = {}
    params = getattr(scn, 'params', None) or {}
    for label, over in parse_variants(params, system_of(scn).schema, scn.file):
        out[label] = scn.with_params({**over, 'report.variants': None})
    return out


def run_variants(scn, built: Dict[str, object] | None = None) -> Dict[str, RunResult]:
    """The comparison runs of ``report.variants``, offline, by label."""
    built = variant_scenarios(scn) if built is None else built
    return {label: run_offline_any(v) for label, v in built.items()}


def write_run(result: RunResult, scn, out: Path, baselines=None, processes: int = 1,
              timings: dict | None = None, compression: str = 'zstd',
              record_every: int = 1, variants=None) -> dict:
    """Bag to ``out/bag``, report to ``out/report``; returns the metrics.

    ``processes`` > 1: the figures are drawn by that many forked processes while
    this one writes the bag (call it with no other thread running). ``timings``:
    filled with the wall time (s) of ``bag`` and ``report`` (the wait after the bag).
    ``compression``: the bag's chunks, ``none`` (as ``ros2 bag record``) or ``zstd``.
    ``record_every``: the bag keeps every n-th step (the report all of them).
    ``variants``: the ``report.variants`` runs by label (drawn with the baselines and in
    ``variants.png``).
    """
    import time
    timings = {} if timings is None else timings
    from .bag import provenance_info, write_result
    from .params import to_params_yaml
    from .report import ReportJob
    out = Path(out)
    mod = (getattr(scn, 'params', None) or {}).get('controller.modification')
    report = ReportJob(result, out / 'report', baselines=baselines or None,
                       thresholds={'recovery': scn.recovery_threshold}, processes=processes,
                       variants=variants or None,
                       main_label=f'modification={mod}' if mod else None)
    # the bag records the parameters the run used (file plus --set), as a params file
    text = f'# {scn.file} as run\n' + to_params_yaml({k: v for k, v in scn.params.items()
                                                      if v is not None})
    t0 = time.perf_counter()
    write_result(result, out / 'bag', scenario_text=text, provenance=provenance_info(),
                 compression=None if compression == 'none' else compression,
                 every=record_every)
    t1 = time.perf_counter()
    metrics = report.wait()
    timings['bag'] = t1 - t0
    timings['report'] = time.perf_counter() - t1
    return metrics


def run_offline_to(scn, out: Path, baselines: bool = True, progress: bool = True,
                   parallel: bool | None = None, timings: dict | None = None,
                   compression: str = 'zstd', record_every: int = 1) -> dict:
    """``ftc-ros run --mode offline``: main run + baselines and variants, bag and report.

    Where this process may use more than one CPU (``parallel=None``: see
    :func:`ftc_ros.cpus.usable_cpus`), the baselines run in a thread beside the
    main run (the compiled kernels release the GIL; the thread then imports what
    the bag and the report need), and the figures are drawn
    by forked processes while the bag is written. Results are the same either
    way (each run is deterministic and shares nothing with the others).
    Progress: steps of the main run, see :class:`ftc_ros.progress.Progress`.
    ``timings``: filled with wall times (s): ``engine`` (the main run), ``baselines``
    (the wait for them after it, or their run), ``bag``, ``report``.
    """
    import threading
    import time

    from .core.blocks import report_progress
    from .cpus import usable_cpus
    from .progress import Progress
    timings = {} if timings is None else timings
    cpus = usable_cpus()
    if parallel is None:
        parallel = cpus > 1
    base: Dict[str, RunResult] = {}
    var: Dict[str, RunResult] = {}
    failed: list = []
    built = variant_scenarios(scn) if baselines else {}    # a bad variant stops us now

    def baseline_thread() -> None:
        try:
            if baselines:
                base.update(run_baselines(scn))
                var.update(run_variants(scn, built))
            # what the bag and the report need next, loaded while the main run goes on
            # (the ROS type store alone takes ~0.9 s to import)
            from .bag import typestore
            from .report import ReportJob  # noqa: F401
            typestore()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            failed.append(exc)

    worker = None
    if parallel:
        worker = threading.Thread(target=baseline_thread, name='baselines', daemon=True)
        worker.start()
    steps = int(round(float(scn.duration) / float(scn.dt)))
    t0 = time.perf_counter()
    with Progress(total=steps, dt=scn.dt, desc='offline', enabled=progress) as bar, \
            report_progress(lambda k, _K: bar.update(k)):
        res = run_offline_any(scn)
    t1 = time.perf_counter()
    if worker is not None:
        worker.join()
        if failed:
            raise failed[0]
    elif baselines:
        base = run_baselines(scn)
        var = run_variants(scn, built)
    timings['engine'] = t1 - t0
    timings['baselines'] = time.perf_counter() - t1
    return write_run(res, scn, out, base, processes=min(cpus, 2) if parallel else 1,
                     timings=timings, compression=compression, record_every=record_every,
                     variants=var)
