import os

import pytest

from roial_torch.studies.files import write_atomically


def test_write_atomically_replaces_a_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "t.csv"
    target.write_text("old\n")
    assert write_atomically(target, lambda fh: fh.write("a,b\r\n1,2\n"), text=True) == target
    assert target.read_bytes() == b"a,b\r\n1,2\n"  # newline="": line ends as written
    write_atomically(target, lambda fh: fh.write(b"\x00\x01"))
    assert target.read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]


def test_write_atomically_without_overwrite_refuses_any_file_there(tmp_path):
    target = tmp_path / "t.json"
    os.symlink(tmp_path / "missing", target)  # even a dangling symlink
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        write_atomically(target, lambda fh: fh.write(b"{}"), overwrite=False)
    assert target.is_symlink() and sorted(p.name for p in tmp_path.iterdir()) == ["t.json"]
    fresh = tmp_path / "new.json"
    write_atomically(fresh, lambda fh: fh.write(b"{}"), overwrite=False)
    assert fresh.read_bytes() == b"{}"


def test_write_atomically_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "cell.parquet"
    target.write_bytes(b"complete")

    def half_then_fail(fh):
        fh.write(b"half")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space left"):
        write_atomically(target, half_then_fail, prefix=".tmp-")
    assert target.read_bytes() == b"complete"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cell.parquet"]


def test_write_atomically_writes_through_no_planted_symlink(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    target = tmp_path / "out.txt"
    os.symlink(victim, target)  # a symlink at the target is replaced, not written through
    write_atomically(target, lambda fh: fh.write("new\n"), text=True)
    assert victim.read_text() == "precious\n" and not target.is_symlink() and target.read_text() == "new\n"
