"""Input files read with one-line errors."""

from pathlib import Path

import pytest

from scanalign.errors import InputError
from scanalign.io.files import read_bytes, read_json, read_text


def test_a_file_that_cannot_be_read_is_named(tmp_path, monkeypatch):
    path = tmp_path / "data0.json"
    path.write_text("{}")

    def denied(self):
        raise PermissionError(13, "Permission denied", str(self))

    # Root reads any file whatever its mode bits, so the refusal is simulated.
    monkeypatch.setattr(Path, "read_bytes", denied)
    with pytest.raises(InputError, match=r"data0.json: cannot be read \(Permission denied\)"):
        read_text(path)


def test_missing_binary_and_malformed_files(tmp_path):
    with pytest.raises(InputError, match="a.json: file is missing"):
        read_bytes(tmp_path / "a.json")
    (tmp_path / "depth1.png").mkdir()
    with pytest.raises(InputError, match="depth1.png: is a folder, not a file"):
        read_bytes(tmp_path / "depth1.png")
    (tmp_path / "b.json").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InputError, match="b.json: not a text file"):
        read_json(tmp_path / "b.json")
    (tmp_path / "c.json").write_text("{")
    with pytest.raises(InputError, match="c.json: not valid JSON"):
        read_json(tmp_path / "c.json")
    (tmp_path / "d.json").write_text('{"a": 1}')
    assert read_json(tmp_path / "d.json") == {"a": 1}
