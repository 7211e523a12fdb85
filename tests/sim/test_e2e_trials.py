"""End-to-end grasp trials: outcomes and causes on the mock physics, determinism, report counts, and a
small `visgrasp trials --protocol paper --limit` run through the real renderer and pipeline.
"""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from visgrasp.control.sim import OBJECTS, LiftProfile, perturbed
from visgrasp.records import WeightEstimate
from visgrasp.sim.e2e_trials import (
    ARMS,
    ORACLE_ARM,
    TrialSettings,
    execute,
    markdown_report,
    run_trials,
    summarize,
    truth_plan,
    write_report,
)

LIFT = LiftProfile(peak_accel_mps2=2.0, duration_s=0.6)


def _truth(rseed, inst, cfg, pipeline, obj):
    """Perception that reports the object's true category, material and mass."""
    return truth_plan(obj), {
        "perceived_category": obj.category,
        "perceived_material": obj.material,
        "perceived_mass_g": obj.total_g,
        "target_ok": True,
    }


@pytest.mark.parametrize(
    "name", ["water bottle", "wine glass", "plastic spoon", "ceramic cup", "cell phone"]
)
def test_true_properties_succeed(name):
    obj = OBJECTS[name]
    plan = truth_plan(obj)
    for arm in ("vision_slip", "vision_only"):
        res = execute(obj, plan, arm, seed=3, lift=LIFT)
        assert res.success, (arm, res)
        assert res.cause is None and res.time_to_stable_s is not None and res.time_to_stable_s > 0
        assert res.final_index_n == pytest.approx(plan.finger_forces_n["index"], rel=1e-6)


def test_mass_underestimated_tenfold_without_slip_control_fails_by_slip():
    obj = OBJECTS["water bottle"]  # 512 g
    light = perturbed(obj, mass_g=obj.mass_g / 10, fluid_g=obj.fluid_g / 10)
    plan = truth_plan(light)
    res = execute(obj, plan, "vision_only", seed=1, lift=LIFT)
    assert not res.success and res.cause == "slip" and res.outcome == "dropped"
    # with slip control the same plan's slip is felt and the force raised (whether in time is the
    # controller's matter: on this 512 g bottle it is not, see docs/benchmarks.md)
    rec = execute(obj, plan, "vision_slip", seed=1, lift=LIFT)
    assert rec.slip_events >= 1 and rec.peak_index_n > 2 * plan.finger_forces_n["index"]


def test_fragile_object_with_excessive_force_fails_by_crush():
    glass = perturbed(OBJECTS["wine glass"], crush_force_n=1.2)  # breaks above 1.2 N per fingertip
    res = execute(glass, None, "slip_only", seed=0, lift=LIFT)  # 2 N per fingertip
    assert not res.success and res.cause == "crush" and res.outcome == "crushed"
    spoon = OBJECTS["plastic spoon"]  # a squeeze-out failure (fragility table) below 2 N
    assert execute(spoon, None, "slip_only", seed=0, lift=LIFT).cause == "squeeze-out"
    assert execute(spoon, truth_plan(spoon), "vision_slip", seed=0, lift=LIFT).success


def test_bad_arm_is_a_clear_error():
    from visgrasp.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown arm 'both'"):
        execute(OBJECTS["apple"], None, "both")
    with pytest.raises(ConfigError, match="needs a grasp plan"):
        execute(OBJECTS["apple"], None, "vision_slip")


def test_runner_is_deterministic_and_arms_share_the_trials():
    st = TrialSettings(protocol="paper", seed=4, limit=6)
    a = run_trials(st, perceive=_truth)
    b = run_trials(st, perceive=_truth)
    assert [t.to_dict() for t in a] == [t.to_dict() for t in b]
    c = run_trials(replace(st, seed=5), perceive=_truth)
    assert [t.true_mass_g for t in a] != [t.true_mass_g for t in c]
    assert [t.object for t in a] == [
        "plastic bottle A",
        "plastic bottle B",
        "plastic spoon",
        "plastic fork",
        "plastic cup",
        "plastic ball",
    ]
    assert all(set(t.arms) == set(ARMS) for t in a)


def _estimate_off(rseed, inst, cfg, pipeline, obj):
    """A perception that fails on every third trial and underestimates the mass tenfold otherwise."""
    from visgrasp.config import ForceConfig
    from visgrasp.physics.force import ForcePlanner

    if rseed % 3 == 0:
        return None, {
            "perception_error": "detection: nothing found",
            "perception_cause": "detection",
        }
    m = obj.total_g / 10
    plan = ForcePlanner(ForceConfig()).plan(
        obj.category, WeightEstimate(grams=m, lower_g=m, upper_g=m, rule="t"), obj.material
    )
    return plan, {"perceived_material": obj.material, "target_ok": True}


def test_report_numbers_equal_the_per_trial_counts(tmp_path):
    trials = run_trials(TrialSettings(protocol="extended", seed=2, limit=9), perceive=_estimate_off)
    s = summarize(trials)
    for arm in ARMS:
        outs = [t.arms[arm] for t in trials]
        a = s["arms"][arm]
        assert a["trials"] == len(trials) == 9
        assert a["successes"] == sum(o.success for o in outs)
        assert a["success_rate"] == pytest.approx(a["successes"] / 9)
        fails = {}
        for o in outs:
            if not o.success:
                fails[o.cause] = fails.get(o.cause, 0) + 1
        assert a["failures"] == fails
        assert sum(a["failures"].values()) == 9 - a["successes"]
        assert sum(g["trials"] for g in a["per_object"].values()) == 9
        assert sum(g["successes"] for g in a["per_grasp_type"].values()) == a["successes"]
    assert s["arms"]["vision_slip"]["perception_failures"] == 3  # render seeds 200000..200008
    assert s["arms"]["vision_only"]["failures"]["detection"] == 3
    assert s["arms"]["slip_only"]["perception_failures"] == 0
    md = markdown_report({2: s}, "extended")
    vs = s["arms"]["vision_slip"]
    assert f"| vision_slip | {vs['success_rate']:.1%} (0.0%) | 9 | 3 |" in md
    write_report(tmp_path, {2: trials}, "extended")
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["per_seed"]["2"]["arms"]["vision_slip"]["successes"] == vs["successes"]
    logged = json.loads((tmp_path / "trials.json").read_text())["2"]
    assert (
        sum(t["arms"]["slip_only"]["success"] for t in logged)
        == s["arms"]["slip_only"]["successes"]
    )
    for png in ("success_per_arm", "success_per_grasp_type", "success_per_object", "forces"):
        assert (tmp_path / f"{png}.png").stat().st_size > 1000


@pytest.mark.slow
def test_cli_paper_protocol_end_to_end(tmp_path, capsys):
    pytest.importorskip("pybullet")
    from visgrasp.cli import main

    out = tmp_path / "rep"
    rc = main(
        [
            "trials",
            "--protocol",
            "paper",
            "--seed",
            "0",
            "--limit",
            "2",
            "--scale",
            "0.5",
            "--json",
            "--out",
            str(out),
            "--oracle-perception",
        ]
    )
    assert rc == 0
    obj = json.loads(capsys.readouterr().out)
    logged = json.loads((out / "trials.json").read_text())["0"]
    assert len(logged) == 2
    # the oracle arm ran on the same rendered scenes: its marker and boxes are true, so it never
    # fails by the marker or the detector
    assert set(obj["arms"]) == {*ARMS, ORACLE_ARM}
    assert not {"marker", "detection"} & set(obj["arms"][ORACLE_ARM]["failures"])
    for t in logged:
        assert t["oracle"] is not None and t["holding_margin"] > 0
    for arm in (*ARMS, ORACLE_ARM):
        a = obj["arms"][arm]
        assert a["trials"] == 2
        assert a["success_rate"] == sum(t["arms"][arm]["success"] for t in logged) / 2
        assert set(a) >= {"success_rate", "trials", "mean_index_force_n", "failures"}
    assert obj["arms"]["slip_only"]["perception_failures"] == 0
    assert (out / "report.md").read_text().startswith("### End-to-end grasp trials")


def test_cli_refuses_a_bad_arm(capsys):
    from visgrasp.cli import main

    rc = main(["trials", "--arms", "nope", "--limit", "1"])
    err = capsys.readouterr().err
    assert rc != 0 and err.count("\n") == 1 and "unknown arm 'nope'" in err


def _fails_detection(rseed, inst, cfg, pipeline, obj):
    return None, {"perception_error": "detection: nothing found", "perception_cause": "detection"}


def _oracle_truth(rseed, inst, cfg, pipeline, obj):
    return _truth(rseed, inst, cfg, pipeline, obj)[0], {
        "perceived_category": obj.category,
        "perceived_material": obj.material,
        "target_ok": True,
    }


def test_oracle_arm_separates_the_detector_from_the_rest():
    st = TrialSettings(protocol="paper", seed=1, limit=4, arms=(*ARMS, ORACLE_ARM))
    trials = run_trials(st, perceive=_fails_detection, perceive_oracle=_oracle_truth)
    s = summarize(trials)
    assert s["arms"]["vision_slip"]["failures"] == {"detection": 4}
    assert s["arms"]["vision_slip"]["perception_failures"] == 4
    assert s["arms"][ORACLE_ARM]["perception_failures"] == 0
    assert s["arms"][ORACLE_ARM]["trials"] == 4 and s["arms"][ORACLE_ARM]["successes"] >= 3
    assert all(t.oracle is not None and t.arms[ORACLE_ARM].outcome != "not-run" for t in trials)
    # the oracle's "no target near the marker" is the target choice's failure, not the detector's
    none = run_trials(
        replace(st, limit=1), perceive=_fails_detection, perceive_oracle=_fails_detection
    )
    assert none[0].arms[ORACLE_ARM].cause == "target"
    md = markdown_report({1: s}, "paper")
    assert f"| {ORACLE_ARM} |" in md


def test_perception_failures_are_named_by_the_stage_that_stopped():
    from visgrasp.errors import NoTargetError, PlanningError
    from visgrasp.records import GraspResult
    from visgrasp.sim.e2e_trials import _perception_cause

    def failed(exc, **records):
        fields = dict.fromkeys(("marker", "target", "size", "material", "weight", "plan"))
        exc.partial = GraspResult.model_construct(**{**fields, **records})
        return exc

    marker, target = object(), object()
    assert _perception_cause(failed(PlanningError("x"))) == "marker"
    assert _perception_cause(failed(NoTargetError("x"), marker=marker)) == "detection"
    # a failure in sizing is not a material failure (it once was: the first missing record
    # looked for after the target was the material)
    assert _perception_cause(failed(PlanningError("x"), marker=marker, target=target)) == "size"
    assert (
        _perception_cause(failed(PlanningError("x"), marker=marker, target=target, size=object()))
        == "material"
    )


def test_trials_beyond_the_glove_are_counted_apart():
    # the draw as it falls (--any-fill): some objects are too heavy for the glove
    st = TrialSettings(protocol="paper", seed=0, limit=15, arms=("slip_only",), holdable_only=False)
    trials = run_trials(st)
    s = summarize(trials)
    beyond = [t for t in trials if t.holding_margin < 1.0]
    assert beyond and s["beyond_glove"] == len(beyond)  # the 1.5 kg glass cup of trial 10
    # no arm holds what the glove cannot
    assert all(not t.arms["slip_only"].success for t in beyond)
    assert s["arms"]["slip_only"]["failures_beyond_glove"] == len(beyond)


def test_paper_protocol_redraws_the_fill_of_objects_no_arm_can_hold():
    kw = dict(protocol="paper", seed=0, limit=15, arms=("slip_only",))
    old = run_trials(TrialSettings(**kw, holdable_only=False))
    new = run_trials(TrialSettings(**kw))
    s = summarize(new)
    assert s["beyond_glove"] == 0  # every trial is a lift some arm could make
    redrawn = [t for t in new if t.fill_redraws > 0]
    assert redrawn and s["fill_redrawn_trials"] == len(redrawn)
    assert s["fill_redraws"] == sum(t.fill_redraws for t in new)
    assert "had their fill level redrawn" in markdown_report({0: s}, "paper")
    for a, b in zip(old, new, strict=True):
        # the same object: only the fluid changed, and only where the old draw was beyond
        assert (a.object, a.friction, a.crush_force_n) == (b.object, b.friction, b.crush_force_n)
        if b.fill_redraws:
            assert a.holding_margin < 1.0 <= b.holding_margin
            assert b.true_mass_g < a.true_mass_g
        else:
            assert a.true_mass_g == b.true_mass_g and a.holding_margin >= 1.0


def test_the_redraw_looks_at_the_true_object_only():
    kw = dict(protocol="paper", seed=1, limit=15)
    alone = run_trials(TrialSettings(**kw, arms=("slip_only",)))
    with_vision = run_trials(
        TrialSettings(**kw, arms=("slip_only", "vision_slip")), perceive=_truth
    )
    assert [(t.true_mass_g, t.fill_redraws) for t in alone] == [
        (t.true_mass_g, t.fill_redraws) for t in with_vision
    ]


def test_paper_instance_with_a_given_fill_keeps_its_shape_and_material():
    import numpy as np

    from visgrasp.sim.catalog import paper_instance

    a = paper_instance("ceramic cup", np.random.default_rng(3))
    b = paper_instance("ceramic cup", np.random.default_rng(3), fill=0.0)
    assert np.allclose(a.model.mesh.vertices, b.model.mesh.vertices)
    assert b.model.fluid_volume_cm3 < a.model.fluid_volume_cm3
    assert a.model.mass_g - a.model.fluid_volume_cm3 == pytest.approx(
        b.model.mass_g - b.model.fluid_volume_cm3
    )
    with pytest.raises(Exception, match="fill level"):
        paper_instance("ceramic cup", np.random.default_rng(3), fill=1.5)


def test_cli_any_fill_keeps_the_old_draw(capsys):
    from visgrasp.cli import main

    base = ["trials", "--arms", "slip_only", "--limit", "15", "--json"]
    assert main(base) == 0
    holdable = json.loads(capsys.readouterr().out)
    assert main([*base, "--any-fill"]) == 0
    old = json.loads(capsys.readouterr().out)
    assert holdable["beyond_glove"] == 0 and holdable["fill_redrawn_trials"] > 0
    assert old["beyond_glove"] > 0 and old["fill_redrawn_trials"] == 0


def test_trials_holdable_only_without_a_slide_are_counted_and_reported():
    """A margin in [1, 1/kinetic ratio): holdable at rest, not once sliding; the summary counts
    exactly those trials and their failures, and the report says so."""
    from visgrasp.sim.e2e_trials import KINETIC_RATIO

    st = TrialSettings(protocol="paper", seed=0, limit=15, arms=("slip_only",))
    trials = run_trials(st)
    s = summarize(trials)
    window = [t for t in trials if 1.0 <= t.holding_margin < 1.0 / KINETIC_RATIO]
    assert s["no_slip_window"] == len(window)
    assert s["arms"]["slip_only"]["failures_no_slip_window"] == sum(
        1 for t in window if not t.arms["slip_only"].success
    )
    # a trial with a margin just inside the window is counted; one outside is not
    inside = replace(trials[0], holding_margin=1.1)
    outside = replace(trials[0], holding_margin=1.0 / KINETIC_RATIO)
    s2 = summarize([inside, outside])
    assert s2["no_slip_window"] == 1
    assert "never lets the object slide" in markdown_report({0: s2}, "paper")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--arms", "slip_only"], "leaves out vision_slip, vision_only"),
        (["--arms", "vision_slip", "--no-oracle", "--no-write"], "--arms and --no-oracle"),
        (["--arms", "slip_hard"], "invalid choice: 'slip_hard'"),
    ],
)
def test_benchmark_arms_checked_before_any_trial(argv, message):
    """benchmarks/e2e_trials.py refuses a subset of the paper's arms that would overwrite the docs'
    section, and contradictory or unknown arms, with one line, before it loads a model."""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "benchmarks" / "e2e_trials.py"
    done = subprocess.run(
        [sys.executable, str(script), "--limit", "1", *argv],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2
    assert message in done.stderr
    assert "Traceback" not in done.stderr
