"""atomic_file: a file is replaced whole or not at all."""

from __future__ import annotations

import pytest

from hrlctf.atomic_file import atomic_file


def test_a_clean_exit_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "a" / "x.json"
    with atomic_file(path, "w") as f:
        f.write("new")
        assert not path.exists()  # nothing is visible before the rename
    assert path.read_text() == "new" and sorted(p.name for p in path.parent.iterdir()) == ["x.json"]


def test_an_error_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "x.bin"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic_file(path, "wb", prefix=".tmp-", suffix=".bin") as f:
        f.write(b"half")
        raise RuntimeError("interrupted")
    assert path.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["x.bin"]
