"""Where ftc_ros finds its shipped scenario files and puts a run's output."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Optional


def find_config(name: str) -> Path:
    """A scenario file shipped in ``config/`` (source tree, then the installed share)."""
    cands = [Path(__file__).resolve().parent.parent / 'config' / name]
    try:
        from ament_index_python import get_package_share_directory
        cands.append(Path(get_package_share_directory('ftc_ros')) / 'config' / name)
    except Exception:  # noqa: BLE001 - not installed through colcon
        pass
    for c in cands:
        if c.exists():
            return c
    raise FileNotFoundError(f'{name}: not found in {", ".join(map(str, cands))}')


def prepare_out(out: Optional[str], name: str) -> Path:
    """The output directory of a run (default ``out/NAME-TIME``); refuses one in use."""
    if out is None:
        out = str(Path('out') / f'{name}-{time.strftime("%Y%m%d-%H%M%S")}')
    p = Path(out)
    if (p / 'bag').exists() or (p / 'report').exists():
        raise FileExistsError(f'--out: {p} already holds a bag or report; choose a new directory '
                              f'(nothing was overwritten)')
    p.mkdir(parents=True, exist_ok=True)
    return p
