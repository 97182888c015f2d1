import os
import stat

import numpy as np

from experiments.trials import atomic_savez, atomic_write_text


def test_atomic_writes_replace_the_file_and_keep_the_usual_permissions(tmp_path):
    mask = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.json", "1")
        atomic_write_text(tmp_path / "a.json", "2")
        atomic_savez(tmp_path / "b.npz", x=np.arange(3))
    finally:
        os.umask(mask)
    assert (tmp_path / "a.json").read_text() == "2"
    np.testing.assert_array_equal(np.load(tmp_path / "b.npz")["x"], np.arange(3))
    for name in ("a.json", "b.npz"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.npz"]  # no temp files
