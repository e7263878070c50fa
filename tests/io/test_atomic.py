"""Atomic writes: OSErrors become OutputErrors naming the file; all_or_nothing lands a
set of outputs together or not at all."""

import errno

import pytest

from scanalign.errors import OutputError
from scanalign.io.atomic import all_or_nothing, atomic_path, write_bytes


def _disk_full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_failed_write_names_the_file_and_leaves_nothing(tmp_path):
    target = tmp_path / "out.json"
    with pytest.raises(OutputError, match=f"{target}: could not be written: No space left on device"):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            _disk_full()
    assert list(tmp_path.iterdir()) == []


def test_a_folder_that_cannot_hold_a_file_is_an_output_error(tmp_path):
    with pytest.raises(OutputError, match="missing/out.json: could not be written"):
        write_bytes(tmp_path / "missing" / "out.json", b"{}")


def test_outputs_land_together_when_every_one_is_written(tmp_path):
    with all_or_nothing():
        write_bytes(tmp_path / "a.json", b"a")
        write_bytes(tmp_path / "b.md", b"b")
        # Nothing is in place until the block ends.
        assert not (tmp_path / "a.json").exists()
    assert (tmp_path / "a.json").read_bytes() == b"a" and (tmp_path / "b.md").read_bytes() == b"b"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.md"]


def test_a_failure_in_the_third_output_leaves_none_of_them(tmp_path, monkeypatch):
    (tmp_path / "a.json").write_bytes(b"old")  # an earlier run's output stays as it was
    with pytest.raises(OutputError, match="c.png"):
        with all_or_nothing():
            write_bytes(tmp_path / "a.json", b"new")
            write_bytes(tmp_path / "b.md", b"b")
            with atomic_path(tmp_path / "c.png"):
                _disk_full()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]
    assert (tmp_path / "a.json").read_bytes() == b"old"


def test_an_inner_block_lands_with_the_outer_one(tmp_path):
    with pytest.raises(RuntimeError):
        with all_or_nothing():
            with all_or_nothing():
                write_bytes(tmp_path / "a.json", b"a")
            raise RuntimeError("later")
    assert list(tmp_path.iterdir()) == []


def test_an_interrupted_block_leaves_no_temporary(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with all_or_nothing():
            write_bytes(tmp_path / "a.json", b"a")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_a_rename_that_fails_deletes_the_temporaries_after_it(tmp_path):
    (tmp_path / "b.md").mkdir()  # a folder in the way: its rename fails
    with pytest.raises(OutputError, match="b.md: could not be written"):
        with all_or_nothing():
            write_bytes(tmp_path / "a.json", b"a")
            write_bytes(tmp_path / "b.md", b"b")
            write_bytes(tmp_path / "c.png", b"c")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.md"]
    assert (tmp_path / "b.md").is_dir()
