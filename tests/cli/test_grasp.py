"""`visgrasp grasp`: plan replay on the mock and on the serial emulator, output, logs, exit codes,
errors; the IMAGE path through the real pipeline when it is importable."""

from __future__ import annotations

import json

import pytest

from visgrasp.cli import main
from visgrasp.control.emulator import EmulatorProcess
from visgrasp.control.log import GraspLog
from visgrasp.control.sim import DEFAULT_ACTUATORS
from visgrasp.records import GraspResult
from visgrasp.sim.trials import equilibrium_plan

FMAX, TMAX = DEFAULT_ACTUATORS[2].max_effort, DEFAULT_ACTUATORS[0].max_effort


@pytest.fixture
def plan_file(tmp_path):
    p = tmp_path / "plan.json"
    p.write_text(
        equilibrium_plan(188, 0.35, "cylinder", force_cap_n=5.0, material="glass").to_json()
    )
    return p


def test_replay_a_plan_on_the_mock(plan_file, capsys):
    assert main(["grasp", "--plan", str(plan_file), "--backend", "mock"]) == 0
    out = capsys.readouterr().out
    assert "plan: cylinder grasp, index 1.19 N" in out
    assert "controller (vision, backend mock): held" in out
    assert "simulated object: held" in out


def test_json_summary_and_log_files(plan_file, tmp_path, capsys):
    log = tmp_path / "g.csv"
    # the water bottle: from 2 N / 200 N*mm the slip-grasp must raise its force (Table 5)
    rc = main(
        [
            "grasp",
            "--plan",
            str(plan_file),
            "--object",
            "water bottle",
            "--mode",
            "baseline",
            "--json",
            "--log",
            str(log),
        ]
    )
    s = json.loads(capsys.readouterr().out)
    assert rc == 0 and s["outcome"] == "held" and s["mode"] == "baseline"
    assert s["initial"] == {"index_force_n": 2.0, "thumb_torque_nmm": 200.0}
    assert s["slip_events"] >= 1 and s["final"]["index_force_n"] > 2.0
    assert s["simulation"]["success"] is True
    rows = GraspLog.rows_from_csv(log.read_text())
    assert len(rows) == s["samples"] and "cmd_index" in rows[0]


def test_a_failed_grasp_exits_1(tmp_path, capsys):
    p = tmp_path / "spoon.json"
    p.write_text(equilibrium_plan(3, 0.4, "tip", material="plastic").to_json())
    rc = main(["grasp", "--plan", str(p), "--object", "plastic spoon", "--mode", "baseline"])
    out = capsys.readouterr().out
    assert rc == 1 and "squeezed-out" in out


def test_a_grasp_result_file_is_accepted_as_a_plan(tmp_path, capsys):
    plan = equilibrium_plan(48, 0.35, "tip", material="metal")
    p = tmp_path / "result.json"
    p.write_text(GraspResult(image_size=(1280, 720), plan=plan).to_json())
    assert main(["grasp", "--plan", str(p), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["plan"]["grasp_type"] == "tip"


def test_over_limit_plan_is_clamped_and_reported(tmp_path, capsys):
    p = tmp_path / "big.json"
    p.write_text(equilibrium_plan(6000, 0.3, "cylinder", force_cap_n=3 * FMAX).to_json())
    main(["grasp", "--plan", str(p), "--json"])
    s = json.loads(capsys.readouterr().out)
    assert s["clamps"] >= 1
    assert s["final"]["index_force_n"] <= FMAX and s["final"]["thumb_torque_nmm"] <= TMAX


def test_grasp_over_the_serial_emulator(plan_file, capsys):
    with EmulatorProcess("--tcp", "0", "--object", "wine glass") as emu:
        # generous watchdogs: the test machine may be loaded; this test is about the command
        rc = main(
            [
                "grasp",
                "--plan",
                str(plan_file),
                "--backend",
                f"serial:{emu.url}",
                "--json",
                "--watchdog-ms",
                "500",
                "--link-timeout-ms",
                "1000",
            ]
        )
    s = json.loads(capsys.readouterr().out)
    assert s["outcome"] == "held", s["error"]
    assert rc == 0 and s["link"]["exchanges"] > 100 and s["link"]["decoder_crc"] == 0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["grasp", "--backend", "mock"], "either an IMAGE or --plan"),
        (["grasp", "img.jpg", "--plan", "p.json"], "either an IMAGE or --plan"),
        (["grasp", "--plan", "nope.json"], "plan file not found: nope.json"),
        (["grasp", "--plan", "{plan}", "--backend", "usb"], "unknown backend 'usb'"),
        (["grasp", "--plan", "{plan}", "--backend", "serial:"], "needs a URL"),
        (["grasp", "--plan", "{plan}", "--object", "anvil"], "unknown simulated object 'anvil'"),
        (["grasp", "--plan", "{plan}", "--log", "x.txt"], "--log must end in .json or .csv"),
        (["grasp", "--plan", "{bad}"], "plan file .* is not JSON"),
        (["grasp", "--plan", "{invalid}"], "'finger_forces_n.index'"),
        (
            ["grasp", "--plan", "{plan}", "--backend", "serial:/dev/does-not-exist"],
            "cannot open serial port",
        ),
        (["grasp", "--plan", "{plan}", "--watchdog-ms", "0"], "--watchdog-ms must be > 0"),
    ],
)
def test_user_errors_are_one_line_and_nonzero(argv, message, plan_file, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    invalid = tmp_path / "invalid.json"
    d = json.loads(plan_file.read_text())
    d["finger_forces_n"]["index"] = -1
    invalid.write_text(json.dumps(d))
    argv = [a.format(plan=plan_file, bad=bad, invalid=invalid) for a in argv]
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0
    import re

    assert any(re.search(message, line) for line in err), err
    assert err[-1].startswith("visgrasp: error:")


def test_image_path_through_the_pipeline(capsys):
    pytest.importorskip(
        "visgrasp.pipeline", reason="visgrasp.pipeline is not written/importable yet"
    )
    from importlib.resources import files

    from visgrasp.errors import MissingDependencyError, WeightsFileError

    img = files("visgrasp") / "data" / "demo_fpv.jpg"
    imu = files("visgrasp") / "data" / "demo_imu.json"
    if not img.is_file():
        pytest.skip("no demo image shipped in visgrasp/data")
    argv = [
        "grasp",
        str(img),
        "--imu",
        str(imu),
        "--material",
        "metal",
        "--backend",
        "mock",
        "--json",
    ]
    try:
        from visgrasp.cli import build_parser

        args = build_parser().parse_args(argv)
        rc = args.func(args)
    except (MissingDependencyError, WeightsFileError) as exc:
        pytest.skip(f"pipeline dependency missing: {exc}")
    s = json.loads(capsys.readouterr().out)
    assert s["target"] is not None and s["plan"]["material"] == "metal"
    assert s["outcome"] in ("held", "lost") and rc == (0 if s["outcome"] == "held" else 1)
    # whatever the plan asked for, nothing beyond the glove's limits was commanded
    assert s["final"]["index_force_n"] <= FMAX and s["final"]["thumb_torque_nmm"] <= TMAX
