"""The plan step of the pipeline: quantile planning under uncertainty with the distribution and
P(hold) in the result; the safety-factor rule on request."""

import pytest

from visgrasp.config import ForceConfig, PipelineConfig
from visgrasp.detect.detector import GivenBoxesDetector
from visgrasp.pipeline import Pipeline
from visgrasp.records import Detection


@pytest.fixture(scope="module")
def frame(fpv_set):
    ann = fpv_set[0]
    tgt = ann.target
    dets = [
        Detection(category=o.category, bbox_xyxy=o.bbox_xyxy, source="given") for o in ann.objects
    ]
    return fpv_set.load_image(ann), ann, tgt, dets


@pytest.mark.parametrize("planning", ["quantile", "safety-factor"])
def test_plan_step(frame, planning):
    img, ann, tgt, dets = frame
    cfg = PipelineConfig(force=ForceConfig(planning=planning))
    pipe = Pipeline(cfg, detector=GivenBoxesDetector(dets), load_default_material_classifier=False)
    r = pipe.run(img, ann.imu, material=tgt.material)
    p = r.plan
    assert p.planning == planning
    assert max(p.finger_forces_n.values()) <= p.force_cap_n + 1e-9
    if planning == "quantile":
        q = p.required_force_quantiles_n
        assert q["q05"] <= q["q50"] <= q["q95"] and 0 < p.p_hold <= 1
        assert p.crush_quantile_n is not None and p.force_cap_n <= p.crush_quantile_n + 1e-9
    else:
        assert p.p_hold is None and p.safety_factor == cfg.force.safety_factor
