"""The one checksummed frame and the one atomic save of the project's files."""
import pytest

from common import frames


def test_a_frame_holds_its_length_and_checksum():
    payload = b"labyrinth" * 10
    data = frames.frame(payload)
    length, crc = frames.HEADER.unpack_from(data)
    assert length == len(payload) and data[frames.HEADER.size:] == payload
    assert frames.intact(payload, crc)
    assert not frames.intact(payload[:-1] + b"X", crc)


def test_an_atomic_write_replaces_the_file_whole_or_not_at_all(tmp_path):
    path = tmp_path / "sub" / "model.safetensors"
    frames.atomic_write(path, b"old")
    frames.atomic_write(path, b"new ", b"parts")
    assert path.read_bytes() == b"new parts"
    with pytest.raises(TypeError):
        frames.atomic_write(path, b"half", None)  # the write fails midway
    assert path.read_bytes() == b"new parts"  # the old file stands
    assert sorted(p.name for p in path.parent.iterdir()) == ["model.safetensors"]  # and no temporary file is left
