"""Compiled kernels are cached in a user folder, never inside the package."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PROBE = """
import json, numba.core.config as nc
import layered_atm.kernels as k, safety.qp as q, layered_atm.perception as f
paths = [k._pair_kernel_all._cache._cache_path, q.solve_pass._cache._cache_path,
         f._sensed_pairs_all._cache._cache_path]
print(json.dumps({"config": nc.CACHE_DIR, "paths": paths}))
"""


def probe(env_updates: dict[str, str | None], code: str = PROBE) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env.update({k: v for k, v in env_updates.items() if v is not None})
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_default_cache_is_the_user_cache_folder(tmp_path):
    res = probe({"HOME": str(tmp_path)})
    want = tmp_path / ".cache" / "layered_atm" / "numba"
    assert Path(res["config"]) == want
    for p in res["paths"]:
        assert Path(p).is_relative_to(want)
        assert not Path(p).is_relative_to(ROOT)


def test_xdg_cache_home_and_numba_cache_dir_are_respected(tmp_path):
    res = probe({"HOME": str(tmp_path), "XDG_CACHE_HOME": str(tmp_path / "xdg")})
    assert Path(res["config"]) == tmp_path / "xdg" / "layered_atm" / "numba"
    res = probe({"HOME": str(tmp_path), "NUMBA_CACHE_DIR": str(tmp_path / "mine")})
    assert Path(res["config"]) == tmp_path / "mine"
    assert all(Path(p).is_relative_to(tmp_path / "mine") for p in res["paths"])


def test_numba_imported_first_still_gets_the_user_folder(tmp_path):
    res = probe({"HOME": str(tmp_path)}, "import numba\n" + PROBE)
    assert all(Path(p).is_relative_to(tmp_path / ".cache") for p in res["paths"])


def test_an_unwritable_home_falls_back_to_the_temp_folder(tmp_path):
    home = tmp_path / "file-not-folder"
    home.write_text("")
    res = probe({"HOME": str(home), "TMPDIR": str(tmp_path)})
    assert Path(res["config"]).parent == tmp_path
    assert Path(res["config"]).name.startswith("layered_atm-numba-")


def _concurrent_saves(tmp_path: Path, monkeypatch) -> dict[str, object]:  # noqa: ANN001
    """Two cache writers (as two processes would be: separate objects, separate lock
    descriptors) save different signatures of one kernel at once, each reading the
    empty index before the other writes it; what a later reader loads per key."""
    import threading
    import time

    from numba.core.caching import IndexDataCacheFile

    read = IndexDataCacheFile._load_index

    def slow_read(self):  # noqa: ANN001, ANN202
        index = read(self)
        time.sleep(0.3)
        return index

    monkeypatch.setattr(IndexDataCacheFile, "_load_index", slow_read)
    tmp_path.mkdir()
    writers = [IndexDataCacheFile(str(tmp_path), "kernel", "stamp") for _ in range(2)]
    threads = [
        threading.Thread(target=w.save, args=(f"sig{k}", f"code of sig{k}"))
        for k, w in enumerate(writers)
    ]
    for t in threads:
        t.start()
        time.sleep(0.05)
    for t in threads:
        t.join()
    monkeypatch.setattr(IndexDataCacheFile, "_load_index", read)
    reader = IndexDataCacheFile(str(tmp_path), "kernel", "stamp")
    return {f"sig{k}": reader.load(f"sig{k}") for k in range(2)}


def test_concurrent_cache_saves_keep_each_signature_with_its_own_code(tmp_path, monkeypatch):
    """numba alone gives both signatures data file 1 (a lost entry, or an index entry
    naming the other signature's machine code: a segmentation fault when loaded); with
    the lock that importing the kernels installs each keeps its own."""
    from numba.core.caching import IndexDataCacheFile

    import layered_atm.kernels  # noqa: F401 - installs the lock
    from layered_atm import kernel_cache

    assert IndexDataCacheFile.save.__layered_atm_locked__
    got = _concurrent_saves(tmp_path / "locked", monkeypatch)
    assert got == {"sig0": "code of sig0", "sig1": "code of sig1"}
    assert (tmp_path / "locked" / kernel_cache.LOCK_NAME).is_file()
    for name in ("save", "load"):  # numba's own methods, as before the lock
        monkeypatch.setattr(IndexDataCacheFile, name, getattr(IndexDataCacheFile, name).__wrapped__)
    got = _concurrent_saves(tmp_path / "plain", monkeypatch)
    assert got != {"sig0": "code of sig0", "sig1": "code of sig1"}


def test_sources_digest_follows_every_module_of_the_kernel_packages(tmp_path):
    from layered_atm import kernel_cache

    for name in ("layered_atm/a.py", "safety/b.py", "controllers/sub/c.py", "other/d.py"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("x = 1\n")
    before = kernel_cache.sources_digest(tmp_path)
    assert kernel_cache.sources_digest(tmp_path) == before
    os.utime(tmp_path / "other/d.py", ns=(1, 1))
    assert kernel_cache.sources_digest(tmp_path) == before  # not a kernel package
    os.utime(tmp_path / "controllers/sub/c.py", ns=(1, 1))
    touched = kernel_cache.sources_digest(tmp_path)
    assert touched != before
    (tmp_path / "safety/b.py").write_text("x = 22\n")
    os.utime(tmp_path / "safety/b.py", ns=(1, 1))
    assert kernel_cache.sources_digest(tmp_path) != touched  # size


def test_the_project_kernels_entries_carry_the_sources_digest(tmp_path):
    """A kernel compiled before an edit of a module it inlines is not loaded after it:
    its index carries the digest of the sources it was compiled from."""
    from numba.core.caching import IndexDataCacheFile

    import layered_atm.kernels  # noqa: F401 - installs the stamp
    from layered_atm import kernel_cache

    own = IndexDataCacheFile(str(tmp_path / "safety_0123abcd"), "pair_cull.f-1.py311", (5.0, 9))
    assert own._source_stamp == ((5.0, 9), kernel_cache.sources_digest())
    other = IndexDataCacheFile(str(tmp_path / "somepkg_0123abcd"), "m.f-1.py311", (5.0, 9))
    assert other._source_stamp == (5.0, 9)
    os.makedirs(own._cache_path)
    own.save("sig", "code")
    assert own.load("sig") == "code"
    later = IndexDataCacheFile(own._cache_path, "pair_cull.f-1.py311", (5.0, 9))
    later._source_stamp = ((5.0, 9), "another digest")  # the sources have changed since
    assert later.load("sig") is None


@pytest.mark.parametrize("ordered", [True, False])
def test_a_save_cut_short_after_a_source_change_never_names_old_code(
    tmp_path, monkeypatch, ordered
):
    """After the sources change (the index reads as empty), a save stopped between its two
    writes: with the project's save the new entry is simply not there (compiled again);
    numba's own names the old entry's data file for it (its machine code, under another
    signature: a crash when loaded)."""
    from numba.core.caching import IndexDataCacheFile

    import layered_atm.kernels  # noqa: F401 - installs the ordered, locked save

    if not ordered:
        monkeypatch.setattr(IndexDataCacheFile, "save", IndexDataCacheFile.save.__wrapped__)
    IndexDataCacheFile(str(tmp_path), "kernel", "old sources").save("sig0", "code of sig0")
    new = IndexDataCacheFile(str(tmp_path), "kernel", "new sources")
    writes = {"index": IndexDataCacheFile._save_index, "data": IndexDataCacheFile._save_data}
    second = "data" if not ordered else "index"  # the write that the stop cuts off

    def stopped(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise KeyboardInterrupt

    monkeypatch.setattr(IndexDataCacheFile, f"_save_{second}", stopped)
    with pytest.raises(KeyboardInterrupt):
        new.save("sig1", "code of sig1")
    monkeypatch.setattr(IndexDataCacheFile, f"_save_{second}", writes[second])
    loaded = IndexDataCacheFile(str(tmp_path), "kernel", "new sources").load("sig1")
    if ordered:
        assert loaded is None
        new.save("sig1", "code of sig1")
        assert IndexDataCacheFile(str(tmp_path), "kernel", "new sources").load("sig1") == (
            "code of sig1"
        )
        assert len(list(tmp_path.glob("kernel.*.nbc"))) == 3  # old, unused, new
    else:
        assert loaded == "code of sig0"
