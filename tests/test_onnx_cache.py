"""The shared pieces of the ONNX export cache: an export is staged and lands whole or not at all."""

import os
import stat

import pytest

from visgrasp import onnx_cache as C


def test_a_staged_export_lands_whole_and_readable(tmp_path):
    folder = tmp_path / "kind"
    with C.staged_onnx(folder, "k1") as tmp:
        assert os.path.dirname(tmp) == str(folder) and not (folder / "k1.onnx").exists()
        with open(tmp, "wb") as fh:
            fh.write(b"graph")
    out = folder / "k1.onnx"
    assert out.read_bytes() == b"graph"
    assert stat.S_IMODE(out.stat().st_mode) == 0o644  # not mkstemp's private 0o600
    assert sorted(p.name for p in folder.iterdir()) == ["k1.onnx"]  # no temporary left


def test_a_failed_export_leaves_nothing_and_keeps_the_old_entry(tmp_path):
    (tmp_path / "k1.onnx").write_bytes(b"old")
    with pytest.raises(RuntimeError, match="check failed"):
        with C.staged_onnx(tmp_path, "k1") as tmp:
            with open(tmp, "wb") as fh:
                fh.write(b"half")
            raise RuntimeError("check failed")
    assert (tmp_path / "k1.onnx").read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k1.onnx"]
    # an interrupt (BaseException) cleans up the same way
    with pytest.raises(KeyboardInterrupt):
        with C.staged_onnx(tmp_path, "k2"):
            raise KeyboardInterrupt
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k1.onnx"]


def test_finishing_an_entry_records_the_file_and_old_entries_are_evicted(tmp_path):
    import json

    for i in range(3):
        (tmp_path / f"k{i}.onnx").write_bytes(b"x" * (i + 1))
        out = C.finish_entry(tmp_path, f"k{i}", {"max_diff": 0.5}, "9.9")
        assert out == tmp_path / f"k{i}.onnx"
        os.utime(tmp_path / f"k{i}.json", (i, i))  # k0 oldest
    data = json.loads((tmp_path / "k2.json").read_text())
    assert data == {
        "max_diff": 0.5,
        "onnx_sha256": C.file_sha256(tmp_path / "k2.onnx"),
        "onnx_bytes": 3,
        "torch": "9.9",
    }
    C.evict(tmp_path, keep=2)  # the least recently used entry goes, its ONNX file with it
    assert sorted(p.name for p in tmp_path.glob("*.json")) == ["k1.json", "k2.json"]
    assert not (tmp_path / "k0.onnx").exists()
