"""Material stage: classifier (MaterialClassifier), CAM/Grad-CAM maps, dense CRF and training.
Nothing heavy is imported here; torch and pydensecrf load when a classifier is built or run."""

import os as _os

# OpenMP threads that spin while they wait make torch on a busy CPU (a 500 Hz control loop beside
# it) 30-80x slower: a 30 ms classification measured 2.3 s with both cores loaded, 83 ms with
# passive waiting (benchmarks in docs/benchmarks.md). Must be set before torch is first imported;
# a user's own setting wins.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# The ONNX Runtime backend registers its loader with MaterialClassifier (numpy only at import).
from . import runtime as _runtime  # noqa: E402,F401
