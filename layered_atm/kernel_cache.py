"""Where the compiled (numba) kernels are cached: a user cache folder, never the package.

numba's ``cache=True`` writes compiled machine code beside the source file, in the
package's ``__pycache__``. Inside an installed package that is wrong twice over: the
folder may not be writable, and ``pip uninstall`` leaves the cache folders behind, where
they import as empty namespace packages and shadow the next (editable) install.

:func:`configure` runs before any kernel is defined (the kernel modules call it first)
and chooses, in this order:

1. ``NUMBA_CACHE_DIR`` when the user set it (numba's own setting);
2. ``$XDG_CACHE_HOME/layered_atm/numba``, by default ``~/.cache/layered_atm/numba``;
3. ``<tempdir>/layered_atm-numba-<uid>`` when the home cache cannot be written.

numba keys every cache file by the source file's full path and modification time, so
an editable checkout and an installed copy never share entries, and a changed kernel
is compiled anew. A kernel also holds the code of the functions it calls from other
modules (inlined) and the constants it reads from them, which numba's key does not
see: a kernel of ``safety.pair_cull`` compiled before an edit of ``safety.turn_row``
would go on running the old row. :func:`configure` therefore stamps the cache entries
of this project's kernels (those in the folders of :data:`PACKAGES`) with
:func:`sources_digest` as well, the path, size and modification time of every module of
those packages: any edit, or another installed version, compiles them anew. Deleting
the folder is always safe (the next run compiles again).

Processes that share the folder. numba saves a kernel's compiled signature by reading
the kernel's index, giving the new entry the first free data-file number, writing the
index and then the data file, with no lock (numba 0.68). Two processes that compile
different signatures of one kernel at once (two runs started together on an empty
cache, with different settings) can both take number 1: the index then names one
signature's file and the file holds the other's machine code, and every later run that
loads it crashes with a segmentation fault. :func:`configure` therefore serialises
numba's cache saves and loads across processes with an advisory lock on ``.lock`` in
the folder (``fcntl.flock``: exclusive while saving, shared while loading; where
``fcntl`` is missing, as on Windows, nothing is locked).

Interrupted saves. numba writes the index before the data file, and after a change of
the sources (its index then reads as empty) it numbers new entries from 1 again, over
the data files of the old entries. A process stopped between the two writes (Ctrl-C, a
worker pool torn down, ``pytest -x``) leaves an index entry naming a data file that
holds another entry's machine code, which crashes every later run that loads it.
:func:`configure` therefore saves an entry's data file first and its index entry after,
and gives a new entry a data-file number that no file in the folder has: an index only
ever names a file written for its own entry, and a save cut short leaves at most an
unused data file.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import itertools
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

try:
    import fcntl
except ImportError:  # Windows: no advisory locks
    fcntl = None

ENV_VAR = "NUMBA_CACHE_DIR"
LOCK_NAME = ".lock"
PACKAGES = ("layered_atm", "safety", "controllers")
"""The packages with compiled kernels, whose modules :func:`sources_digest` covers."""


def default_cache_dir() -> Path:
    """The user cache folder for compiled kernels (see the module docstring)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "layered_atm" / "numba"


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe."):
            pass
    except OSError:
        return False
    return True


def configure() -> Path:
    """Point numba's kernel cache at a user folder unless ``NUMBA_CACHE_DIR`` is set;
    return the folder in use. Idempotent."""
    chosen = os.environ.get(ENV_VAR)
    if not chosen:
        path = default_cache_dir()
        if not _writable(path):
            uid = os.getuid() if hasattr(os, "getuid") else "user"
            path = Path(tempfile.gettempdir()) / f"layered_atm-numba-{uid}"
        chosen = str(path)
        os.environ[ENV_VAR] = chosen
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba imported before us: its config has already read the env
        config.CACHE_DIR = chosen
    lock_cache_files()
    stamp_cache_files()
    return Path(chosen)


def sources_digest(root: Path | str | None = None) -> str:
    """A digest (16 hex digits) of the relative path, size and modification time (ns) of
    every module of :data:`PACKAGES` under ``root`` (default: the folder that holds this
    package)."""
    base = Path(__file__).resolve().parent.parent if root is None else Path(root)
    if root is None:
        return _own_digest(base)
    return _digest(base)


@functools.cache
def _own_digest(base: Path) -> str:
    return _digest(base)


def _digest(base: Path) -> str:
    h = hashlib.sha256()
    for package in PACKAGES:
        for path in sorted((base / package).rglob("*.py")):
            st = path.stat()
            h.update(
                f"{path.relative_to(base).as_posix()}:{st.st_size}:{st.st_mtime_ns}\n".encode()
            )
    return h.hexdigest()[:16]


def _own_entry(cache_path: str) -> bool:
    """Whether numba's cache folder ``cache_path`` holds a kernel of :data:`PACKAGES`
    (numba names it ``<package>_<hash of the source folder>``)."""
    name = os.path.basename(os.path.normpath(cache_path))
    return any(name.startswith(package + "_") for package in PACKAGES)


def stamp_cache_files() -> None:
    """Key the cache entries of this project's kernels by :func:`sources_digest` beside
    numba's source stamp (module docstring). Idempotent."""
    from numba.core.caching import IndexDataCacheFile

    init = IndexDataCacheFile.__init__
    if getattr(init, "__layered_atm_stamped__", False):
        return

    @functools.wraps(init)
    def stamped(self: Any, cache_path: str, filename_base: str, source_stamp: Any) -> None:  # noqa: ANN401
        if _own_entry(cache_path):
            source_stamp = (source_stamp, sources_digest())
        init(self, cache_path, filename_base, source_stamp)

    stamped.__layered_atm_stamped__ = True
    IndexDataCacheFile.__init__ = stamped


@contextlib.contextmanager
def cache_lock(folder: Path | str, exclusive: bool) -> Iterator[None]:
    """Hold the advisory lock of the cache folder ``folder`` (its :data:`LOCK_NAME`):
    exclusive or shared; nothing where ``fcntl`` is missing or the lock file cannot be
    opened (a read-only cache is only ever loaded)."""
    if fcntl is None:
        yield
        return
    try:
        fd = os.open(os.path.join(folder, LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def _locked(method: Callable[..., Any], exclusive: bool) -> Callable[..., Any]:
    @functools.wraps(method)
    def call(self: Any, *args: Any, **kwargs: Any) -> Any:  # noqa: ANN401
        with cache_lock(self._cache_path, exclusive):
            return method(self, *args, **kwargs)

    call.__layered_atm_locked__ = True
    return call


def lock_cache_files() -> None:
    """Make numba's cache saves (index and data file together) exclusive and its loads
    shared across processes (module docstring, "Processes that share the folder").
    Idempotent."""
    from numba.core.caching import IndexDataCacheFile

    if not getattr(IndexDataCacheFile.save, "__layered_atm_locked__", False):
        locked = _locked(_save_data_first, True)
        locked.__wrapped__ = IndexDataCacheFile.save  # numba's own, as the tests compare
        IndexDataCacheFile.save = locked
    if not getattr(IndexDataCacheFile.load, "__layered_atm_locked__", False):
        IndexDataCacheFile.load = _locked(IndexDataCacheFile.load, False)


def _save_data_first(self: Any, key: Any, data: Any) -> None:  # noqa: ANN401
    """numba's ``IndexDataCacheFile.save`` with the data file written before the index
    entry, and a new entry's data file numbered past every file in the folder (module
    docstring, "Interrupted saves")."""
    overloads = self._load_index()
    data_name = overloads.get(key)
    if data_name is not None:  # the entry's own file, replaced whole (numba writes atomically)
        self._save_data(data_name, data)
        return
    taken = set(overloads.values())
    for number in itertools.count(1):
        data_name = self._data_name(number)
        if data_name not in taken and not os.path.exists(self._data_path(data_name)):
            break
    self._save_data(data_name, data)
    overloads[key] = data_name
    self._save_index(overloads)
