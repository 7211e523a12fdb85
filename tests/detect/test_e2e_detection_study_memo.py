"""benchmarks/e2e_detection_study.py memoizes the head's forwards: the memo key names the head file,
so a candidate head (a variant's `learned_head_path`) never answers from the shipped head's entries."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "e2e_detection_study.py"


def _study_module():
    spec = importlib.util.spec_from_file_location("e2e_detection_study", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_head_key_is_the_head_files_sha256(tmp_path):
    from visgrasp import weights as W

    mod = _study_module()
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    a.write_bytes(b"one head")
    b.write_bytes(b"another head")
    assert mod.head_key(a) == W.sha256_of(a)[:16]
    assert mod.head_key(a) != mod.head_key(b)
    assert mod.head_key(None) == W.DETECTOR_DEFAULT.sha256[:16]  # the shipped head's file


def test_memo_tags_keep_two_heads_apart(tmp_path):
    """The same crop through two Memo wrappers whose tags differ by head runs both detectors."""
    mod = _study_module()

    class Fake:
        def __init__(self, answer):
            self.answer, self.calls = answer, 0

        def detect(self, image_bgr, long_px=None):
            self.calls += 1
            return self.answer

    store: dict = {}
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    a.write_bytes(b"one head")
    b.write_bytes(b"another head")
    first, second = Fake(["a"]), Fake(["b"])
    img = np.zeros((8, 8, 3), np.uint8)
    m1 = mod.Memo(first, f"head@{mod.head_key(a)}", store)
    m2 = mod.Memo(second, f"head@{mod.head_key(b)}", store)
    assert m1.detect(img) == ["a"] and m2.detect(img) == ["b"]
    assert m1.detect(img) == ["a"] and (first.calls, second.calls) == (1, 1)
