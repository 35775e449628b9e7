"""The registry of systems: each plant/controller family a plug-in with one System object.

ftc_ros ships two systems here, one package each (``kamali/``,
``cooperating_arms/``); an outside package adds one through the entry-point
group ``ftc_ros.systems`` (``name = "package.module:SYSTEM"`` in its
``pyproject.toml``), with no edit of ftc_ros. A scenario file names its system
in ``scenario.system``. Everything else in ftc_ros reaches a system only through
:func:`system_named` / :func:`system_of` and the :class:`ftc_ros.core.system.System`
interface.

Nothing here imports a system before it is asked for, so listing the systems
(and hashing their sources for the kernel cache, :func:`source_roots`) is cheap.
"""
from __future__ import annotations

import functools
import importlib
import importlib.util
import os
from pathlib import Path
from typing import Dict, List

#: entry-point group outside packages register their System object under
ENTRY_POINT_GROUP = 'ftc_ros.systems'

#: the systems that ship with ftc_ros: name -> 'module:attribute'
BUILTIN: Dict[str, str] = {
    'kamali': 'ftc_ros.systems.kamali:SYSTEM',
    'cooperating_arms': 'ftc_ros.systems.cooperating_arms:SYSTEM',
}

#: the system of a scenario file without ``scenario.system``, and of ``ftc-ros demo``
DEFAULT = 'kamali'

_loaded: Dict[str, object] = {}


class UnknownSystem(ValueError):
    """A scenario names a system no package registered."""


@functools.lru_cache(maxsize=1)
def _entry_points() -> Dict[str, str]:
    """The group's entry points on sys.path, name -> 'module:attribute' (first one wins).

    Reads the installed distributions' ``entry_points.txt`` (the format
    ``importlib.metadata`` reads) directly: every node process does this before
    its first kernel loads, and ``metadata.entry_points(group=...)`` took 82 ms
    here against 14 ms for this scan (160 distributions in the venv).
    """
    import configparser
    import sys
    found: Dict[str, str] = {}
    for d in sys.path:
        try:
            entries = list(os.scandir(d or '.'))
        except OSError:
            continue
        for e in sorted(entries, key=lambda x: x.name):
            if not e.name.endswith(('.dist-info', '.egg-info')):
                continue
            try:
                with open(os.path.join(e.path, 'entry_points.txt'), encoding='utf-8') as fh:
                    text = fh.read()
            except OSError:
                continue
            if f'[{ENTRY_POINT_GROUP}]' not in text:
                continue
            cp = configparser.ConfigParser(delimiters=('=',), interpolation=None)
            cp.optionxform = str
            try:
                cp.read_string(text)
            except configparser.Error:
                continue            # broken metadata of one package: skip it
            for name, value in cp[ENTRY_POINT_GROUP].items():
                found.setdefault(name.strip(), value.strip())
    return found


def registered() -> Dict[str, str]:
    """Name -> 'module:attribute' of every system (built-in first, then entry points)."""
    out = dict(BUILTIN)
    for name, value in _entry_points().items():
        out.setdefault(name, value)
    return out


def names() -> List[str]:
    """Names of every registered system."""
    return list(registered())


def system_named(name, where: str = 'scenario.system'):
    """The System object registered as ``name`` (None: the default system).

    Raises :class:`UnknownSystem` naming ``where`` and the registered names.
    """
    name = DEFAULT if name in (None, '') else str(name)
    if name in _loaded:
        return _loaded[name]
    reg = registered()
    if name not in reg:
        raise UnknownSystem(f'{where}: expected one of {", ".join(reg)}, found {name!r}')
    mod_name, _, attr = reg[name].partition(':')
    obj = importlib.import_module(mod_name)
    for part in (attr or 'SYSTEM').split('.'):
        obj = getattr(obj, part)
    if getattr(obj, 'name', None) != name:
        raise UnknownSystem(f'{where}: {reg[name]} is registered as {name!r} but calls itself '
                            f'{getattr(obj, "name", None)!r}')
    _loaded[name] = obj
    return obj


def system_of(scn):
    """The System object of a scenario (its ``system`` attribute)."""
    return system_named(getattr(scn, 'system', None), f'{getattr(scn, "file", "")}: system')


def default_system():
    """The system ``ftc-ros demo`` runs."""
    return system_named(DEFAULT)


def source_roots() -> List[Path]:
    """Folders (or files) holding every registered system's code, found without importing it.

    The kernel cache key (:mod:`ftc_ros.core.jit`) hashes them: numba does not
    see that a kernel another module calls has changed.
    """
    roots = [Path(__file__).resolve().parent]
    for value in _entry_points().values():
        mod = value.partition(':')[0]
        if mod.startswith(__name__ + '.'):
            continue            # a built-in, registered by entry point too: hashed above
        top = mod.split('.')[0]
        try:
            spec = importlib.util.find_spec(top)
        except (ImportError, ValueError):
            continue
        if spec is None:
            continue
        if spec.submodule_search_locations:
            roots.extend(Path(p).resolve() for p in spec.submodule_search_locations)
        elif spec.origin:
            roots.append(Path(spec.origin).resolve())
    return roots
