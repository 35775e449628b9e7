"""The package's shape: systems stay in their folders, every module imports on its own.

* No registered system's name, nor the name of the package that holds it, appears
  (case-insensitive, as a whole word, camelCase split) in identifiers, strings or
  comments of ``ftc_ros``'s ``.py`` files outside ``ftc_ros/systems/``: a system is
  reached only through the registry, so a fourth one needs no edit elsewhere.
* Every module of the package imports in a fresh interpreter on its own (an import
  cycle shows up as an ImportError in one of them).
* The mode and source codes of :mod:`ftc_ros.core.actuators` are the ``.msg`` constants.
"""
from __future__ import annotations

import os
import pkgutil
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

import ftc_ros
from ftc_ros import systems

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / 'ftc_ros'


def system_words():
    """Each registered system's name and the last part of its package's module path."""
    words = set()
    for name, value in systems.registered().items():
        words.add(name.lower())
        mod = value.partition(':')[0]
        parts = mod.split('.')
        words.add((parts[-1] if parts[0] == 'ftc_ros' else parts[0]).lower())
    return sorted(words)


def mentions(text: str, word: str) -> list[int]:
    """Line numbers where ``word`` stands as a whole word (camelCase split, any case)."""
    split = re.sub(r'([a-z0-9])([A-Z])', r'\1_\2', text).lower()
    pat = re.compile(r'(?<![a-z])' + re.escape(word) + r'(?![a-z])')
    return [i + 1 for i, line in enumerate(split.splitlines()) if pat.search(line)]


def test_the_detector_finds_names_in_identifiers_strings_and_comments():
    assert mentions('class KamaliScenario:', 'kamali') == [1]
    assert mentions("x = 1\ncfg = 'kamali2017.yaml'", 'kamali') == [2]
    assert mentions('# see cooperating_arms here', 'cooperating_arms') == [1]
    assert mentions('if s == "Cooperating_Arms":', 'cooperating_arms') == [1]
    assert mentions('kamalis = 1  # not the word', 'kamali') == []


def test_registry_lists_the_shipped_systems():
    names = systems.names()
    assert len(names) >= 2
    for name in names:
        sysobj = systems.system_named(name)
        assert sysobj.name == name
        assert list(sysobj.schema['scenario.system'].choices) == [name]


def test_the_entry_point_scan_finds_what_importlib_metadata_finds():
    from importlib import metadata
    want = {ep.name: ep.value for ep in metadata.entry_points(group=systems.ENTRY_POINT_GROUP)}
    assert systems._entry_points() == want


def test_no_system_is_named_outside_its_folder():
    words = system_words()
    assert words, 'no registered system'
    found = []
    for f in sorted(PKG.rglob('*.py')):
        rel = f.relative_to(ROOT)
        if rel.parts[:2] == ('ftc_ros', 'systems'):
            continue
        text = f.read_text(encoding='utf-8')
        for w in words:
            for line in mentions(text, w):
                found.append(f'{rel}:{line}: {w}')
    assert not found, 'system names outside ftc_ros/systems/:\n' + '\n'.join(found)


def package_modules():
    """Every module of ftc_ros, by dotted name."""
    out = ['ftc_ros']
    for info in pkgutil.walk_packages(ftc_ros.__path__, 'ftc_ros.'):
        out.append(info.name)
    return sorted(out)


def test_every_module_imports_alone_in_a_fresh_interpreter():
    mods = package_modules()
    assert 'ftc_ros.systems.kamali.engine' in mods and 'ftc_ros.nodes.plant_sim' in mods

    def try_import(mod):
        p = subprocess.run([sys.executable, '-c', f'import {mod}'], capture_output=True,
                           text=True, timeout=300, env={**os.environ})
        return mod, p.returncode, p.stderr.strip().splitlines()[-1:] if p.returncode else []

    with ThreadPoolExecutor(max_workers=2) as ex:
        results = list(ex.map(try_import, mods))
    bad = [f'{m}: {err}' for m, rc, err in results if rc != 0]
    assert not bad, 'modules that do not import on their own:\n' + '\n'.join(bad)


def msg_constants(name: str, prefix: str) -> dict[str, int]:
    """``PREFIX_X=n`` constants of a .msg (or .srv) file in msg_defs/."""
    path = ROOT / 'msg_defs' / 'msg' / f'{name}.msg'
    text = (path if path.exists() else ROOT / 'msg_defs' / 'srv' / f'{name}.srv').read_text()
    return {m.group(1): int(m.group(2))
            for m in re.finditer(rf'^\s*uint8\s+{prefix}_(\w+)=(\d+)', text, re.M)}


def test_mode_and_source_codes_are_the_message_constants():
    from ftc_ros.core import actuators as a
    from ftc_ros.core import codes as c
    modes = msg_constants('FailureEvent', 'MODE')
    assert modes == {'HEALTHY': a.HEALTHY, 'STUCK': a.STUCK, 'LOCK_IN_PLACE': a.LOCK_IN_PLACE,
                     'FLOAT': a.FLOAT, 'HARD_OVER': a.HARD_OVER,
                     'LOSS_OF_EFFECTIVENESS': a.LOSS_OF_EFFECTIVENESS, 'LAG': c.LAG,
                     'RATE_LIMIT': c.RATE_LIMIT, 'BIAS': c.BIAS, 'DRIFT': c.DRIFT,
                     'SCALE': c.SCALE, 'NOISE': c.NOISE, 'GARBAGE': c.GARBAGE,
                     'DELAYED': c.DELAYED, 'SLOW': c.SLOW, 'DROPOUT': c.DROPOUT,
                     'INTERMITTENT': c.INTERMITTENT}
    assert len(a.MODE_NAMES) == len(modes)
    # the service copies the message's constants
    assert msg_constants('InjectFailure', 'MODE') == modes
    assert msg_constants('FailureEvent', 'TARGET') == msg_constants('InjectFailure', 'TARGET') \
        == {n.upper(): i for i, n in enumerate(c.TARGET_NAMES)}
    assert all(a.mode_from_name(n) == i for i, n in enumerate(a.MODE_NAMES))
    sources = msg_constants('FailureEvent', 'SOURCE')
    assert sources == {n.upper(): i for i, n in enumerate(a.SOURCE_NAMES)}


@pytest.mark.parametrize('name', ['ftc_ros.core', 'ftc_ros.systems'])
def test_numerics_never_import_rclpy(name):
    """core/ and the systems' numerics run without ROS (messages are built lazily)."""
    code = ('import sys, importlib, pkgutil\n'
            f'import {name} as p\n'
            'for i in pkgutil.walk_packages(p.__path__, p.__name__ + "."):\n'
            '    importlib.import_module(i.name)\n'
            'bad = [m for m in sys.modules if m == "rclpy" or m.startswith("rclpy.")]\n'
            'print(",".join(bad)); sys.exit(1 if bad else 0)\n')
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, f'{name} imports rclpy: {p.stdout} {p.stderr[-2000:]}'
