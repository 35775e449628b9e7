"""Provenance of a bag: ftc_ros version, git commit, Python and package versions."""
from __future__ import annotations

import importlib.metadata
import json
import re
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

_PROVENANCE_PACKAGES = {
    'numpy': ('numpy',), 'scipy': ('scipy',), 'numba': ('numba',),
    'rclpy': ('ros-rclpy', 'rclpy'), 'rosbags': ('rosbags',), 'mcap': ('mcap',),
    'mcap_ros2': ('mcap-ros2-support',),
}


def provenance_info() -> dict[str, str]:
    """Where a bag came from: ftc_ros version, git commit, Python and package versions.

    Flat ``str -> str``; entries that cannot be determined are left out
    (no git checkout or no commit, a package not installed).
    """
    from ftc_ros import __version__
    info = {'ftc_ros': __version__, 'python': sys.version.split()[0]}
    root = Path(__file__).resolve().parents[2]
    if (root / '.git').exists():
        try:
            out = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=root, capture_output=True,
                                 text=True, timeout=10, check=False)
            commit = out.stdout.strip()
            if out.returncode == 0 and re.fullmatch(r'[0-9a-f]{40,64}', commit):
                info['git_commit'] = commit
                dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no'],
                                       cwd=root, capture_output=True, text=True, timeout=10,
                                       check=False)
                if dirty.returncode == 0:
                    info['git_dirty'] = 'true' if dirty.stdout.strip() else 'false'
        except (OSError, subprocess.SubprocessError):
            pass
    for key, dists in _PROVENANCE_PACKAGES.items():
        for dist in dists:
            try:
                info[key] = importlib.metadata.version(dist)
                break
            except importlib.metadata.PackageNotFoundError:
                continue
    return info


def flat_strings(data: Mapping[str, Any]) -> dict[str, str]:
    """``str -> str`` form of a mapping (non-string values as JSON), for MCAP metadata."""
    return {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True)
            for k, v in data.items()}


def dist_version(dist: str) -> str:
    """Installed version of a distribution ('unknown' when it is not installed)."""
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return 'unknown'
