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
