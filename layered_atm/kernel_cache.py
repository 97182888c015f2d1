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
is compiled anew. Deleting the folder is always safe (the next run compiles again,
about 15 s).
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

ENV_VAR = "NUMBA_CACHE_DIR"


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
    return Path(chosen)
