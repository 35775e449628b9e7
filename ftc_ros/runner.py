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


def write_run(result: RunResult, scn, out: Path, baselines=None) -> dict:
    """Bag to ``out/bag``, report to ``out/report``; returns the metrics."""
    from .bag import provenance_info, write_result
    from .report import write_report
    out = Path(out)
    from .params import to_params_yaml
    # the bag records the parameters the run used (file plus --set), as a params file
    text = f'# {scn.file} as run\n' + to_params_yaml({k: v for k, v in scn.params.items()
                                                      if v is not None})
    write_result(result, out / 'bag', scenario_text=text, provenance=provenance_info(),
                 compression='zstd')
    return write_report(result, out / 'report', baselines=baselines or None,
                        thresholds={'recovery': scn.recovery_threshold})


def run_offline_to(scn, out: Path, baselines: bool = True) -> dict:
    """``ftc-ros run --mode offline``: main run + baselines, bag and report."""
    res = run_offline_any(scn)
    base = run_baselines(scn) if baselines else {}
    return write_run(res, scn, out, base)
