"""Numba's on-disk cache for this package, keyed by all of the package's kernel sources.

Numba keys a cached function by its own file only. Our kernels inline helpers from other
files (``rotations.py``, ``model/_generated.py``, the layouts of ``control/layout.py``, which
numba freezes into the machine code as constants), so editing a helper left stale machine
code in the callers' caches and the README had to tell developers to wipe them by hand.

Here every cached function of the package is stored under one directory named by a hash of
the source of every package module that uses ``njit`` and of every module of ``control/``
and ``model/`` (whose plain constants the kernels freeze):
``uam_offboard/__pycache__/numba-<hash>/`` (or ``$NUMBA_CACHE_DIR/uam_offboard-<hash>/`` when
that is set, or ``~/.cache/uam_offboard/numba-<hash>/`` when the package is read-only).
Any edit of any kernel source gives a new hash, hence a fresh directory and a recompile of
everything; the previous directories are pruned (the newest 3 are kept). Nothing to wipe.

``install()`` is called by the kernel modules of ``model/`` and ``control/`` at import; it
registers the locator (idempotent) and moves the caches of the package's functions that
were decorated before it ran (e.g. ``rotations.py``) onto it. Functions outside the package
keep numba's own locators.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from pathlib import Path

PKG = Path(__file__).resolve().parent
_KEEP = 3
_state: dict = {}


# besides every file that uses njit: the packages whose plain-Python constants the kernels
# freeze into their machine code (control/layout.py's offsets, model/_generated.py's PRM)
_ALWAYS = ("control", "model")


def kernel_sources(root: Path = PKG) -> list[Path]:
    """The package's kernel sources, in a stable order: every module that uses ``njit``
    and every module of control/ and model/."""
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if d != "__pycache__" and not d.startswith("."))
        for fn in sorted(filenames):
            if not fn.endswith(".py"):
                continue
            p = Path(dirpath) / fn
            rel = p.relative_to(root)
            try:
                if rel.parts[0] in _ALWAYS or b"njit" in p.read_bytes():
                    out.append(p)
            except OSError:
                continue
    return sorted(out)


def sources_hash(root: Path = PKG) -> str:
    """sha256 (16 hex digits) over the relative paths and contents of kernel_sources()."""
    h = hashlib.sha256()
    for p in kernel_sources(root):
        h.update(str(p.relative_to(root)).encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


def _writable_dir(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return True
    except OSError:
        return False


def cache_root() -> Path:
    """The directory of this source state's caches (created)."""
    if "root" in _state:
        return _state["root"]
    digest = sources_hash()
    env = os.environ.get("NUMBA_CACHE_DIR")
    candidates = ([Path(env) / f"uam_offboard-{digest}"] if env else []) + [
        PKG / "__pycache__" / f"numba-{digest}",
        Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "uam_offboard" / f"numba-{digest}",
    ]
    for root in candidates:
        if _writable_dir(root):
            _prune(root)
            _state["root"] = root
            return root
    _state["root"] = candidates[-1]
    return candidates[-1]


def _prune(root: Path) -> None:
    prefix = root.name.rsplit("-", 1)[0] + "-"
    try:
        olds = sorted((d for d in root.parent.iterdir() if d.is_dir() and d.name.startswith(prefix)
                       and d != root), key=lambda d: d.stat().st_mtime, reverse=True)
    except OSError:
        return
    for d in olds[_KEEP - 1:]:
        shutil.rmtree(d, ignore_errors=True)


def _locator_class():
    from numba.core.caching import _CacheLocator

    class PackageSourcesLocator(_CacheLocator):
        """Cache of a package function: under cache_root(), stamped with the sources hash."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            rel = Path(py_file).resolve().parent.relative_to(PKG)
            self._cache_path = str(cache_root() / rel)

        def ensure_cache_path(self):
            Path(self._cache_path).mkdir(parents=True, exist_ok=True)

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return sources_hash_cached()

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            try:
                Path(py_file).resolve().relative_to(PKG)
            except (ValueError, OSError):
                return None            # not ours: numba's own locators decide
            self = cls(py_func, py_file)
            try:
                self.ensure_cache_path()
            except OSError:
                return None
            return self

    return PackageSourcesLocator


def sources_hash_cached() -> str:
    if "hash" not in _state:
        _state["hash"] = cache_root().name.rsplit("-", 1)[1]
    return _state["hash"]


def install() -> None:
    """Register the locator first in numba's list and re-home the caches of the package's
    functions that were decorated before (their machine code is not loaded until first call)."""
    if _state.get("installed"):
        return
    from numba.core import caching
    from numba.core.registry import CPUDispatcher

    impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
    cls = _locator_class()
    impl._locator_classes.insert(0, cls)
    _state["installed"] = True
    _state["locator"] = cls
    for name, mod in list(sys.modules.items()):
        if not (name == "uam_offboard" or name.startswith("uam_offboard.")) or mod is None:
            continue
        for obj in list(vars(mod).values()):
            if isinstance(obj, CPUDispatcher) and obj._cache is not None \
                    and type(obj._cache).__name__ == "FunctionCache" \
                    and not isinstance(obj._cache._impl.locator, cls) \
                    and not obj.overloads:
                obj.enable_caching()
