"""The faults schedule is validated like the rest of the configuration: every bad entry is one
line naming the file, the entry's index and the key; a valid one gets its defaults."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from hil import config
from hil.cli import main
from hil.config import ConfigError
from hil.faults.spec import MALFORMED_TYPES, FaultPlan, dump, load_file, parse, plan_of

ROOT = Path(__file__).resolve().parents[1]
NODES = [0, 1]
LOSS = {"kind": "frame_loss", "start": 1.0, "duration": 0.5, "rate": 0.2}


def entry(**kw: Any) -> dict[str, Any]:
    return {**LOSS, **kw}


def without(d: dict[str, Any], key: str) -> dict[str, Any]:
    return {k: v for k, v in d.items() if k != key}


TOP = [
    ([1, 2], "faults: must be a mapping (seed, clock, schedule)"),
    ({"seeds": 1, "schedule": []}, "faults.seeds: unknown key (known here: seed, clock, schedule)"),
    ({"seed": "x", "schedule": []}, "faults.seed: must be an integer, got str 'x'"),
    ({"seed": 1.5, "schedule": []}, "faults.seed: must be an integer"),
    ({"seed": -1, "schedule": []}, "faults.seed: must be >= 0, got -1"),
    ({"clock": "wall", "schedule": []}, "faults.clock: must be one of plan, plant, got 'wall'"),
    ({"seed": 1}, "faults.schedule: missing key"),
    ({"schedule": {"kind": "silent"}}, "faults.schedule: must be a list of faults, got dict"),
]

ENTRIES = [
    ("loss", "faults.schedule[0]: must be a mapping with kind, start"),
    (without(LOSS, "kind"), "faults.schedule[0].kind: missing key (one of frame_loss, delay"),
    (entry(kind="gremlins"), "faults.schedule[0].kind: must be one of frame_loss"),
    (entry(node=1), "faults.schedule[0].node: unknown key for a frame_loss fault (known: kind"),
    (without(LOSS, "start"), "faults.schedule[0].start: missing key"),
    (entry(start=-1), "faults.schedule[0].start: must be >= 0, got -1"),
    (entry(start="soon"), "faults.schedule[0].start: must be a number, got str 'soon'"),
    (entry(start=float("nan")), "faults.schedule[0].start: must be finite, got nan"),
    (entry(start=True), "faults.schedule[0].start: must be a number, got bool"),
    (entry(duration=0), "faults.schedule[0].duration: must be > 0, got 0.0"),
    (entry(duration=float("inf")), "faults.schedule[0].duration: must be finite"),
    (entry(rate=1.5), "faults.schedule[0].rate: must be between 0.0 and 1.0, got 1.5"),
    (entry(rate=-0.1), "faults.schedule[0].rate: must be between 0.0 and 1.0"),
    (entry(burst=0), "faults.schedule[0].burst: must be between 1 and 1000000, got 0"),
    (entry(burst=2.5), "faults.schedule[0].burst: must be an integer, got float 2.5"),
    (entry(direction="up"), "faults.schedule[0].direction: must be one of both, feedback, comm"),
    (entry(nodes=1), "faults.schedule[0].nodes: must be a list of node ids, got 1"),
    (entry(nodes=[0, 5]), "faults.schedule[0].nodes: 5 is not a configured node (configured: 0"),
    (entry(nodes=["a"]), "faults.schedule[0].nodes: must be an integer, got str 'a'"),
    ({"kind": "delay", "start": 0}, "faults.schedule[0].delay: missing key (added latency [s])"),
    ({"kind": "delay", "start": 0, "delay": 11}, "faults.schedule[0].delay: must be between 0.0"),
    (
        {"kind": "delay", "start": 0, "delay": 0.01, "jitter": -1},
        "faults.schedule[0].jitter: must be between 0.0 and 10.0",
    ),
    (
        {"kind": "delay", "start": 0, "delay": 0.01, "stamp": "send"},
        "faults.schedule[0].stamp: must be one of arrival, origin, got 'send'",
    ),
    ({"kind": "reorder", "start": 0, "rate": 2}, "faults.schedule[0].rate: must be between"),
    ({"kind": "duplicate", "start": 0, "rate": "often"}, "faults.schedule[0].rate: must be a"),
    ({"kind": "silent", "start": 0}, "faults.schedule[0].node: missing key (the node id)"),
    ({"kind": "silent", "start": 0, "node": 9}, "faults.schedule[0].node: 9 is not a configured"),
    ({"kind": "silent", "start": 0, "node": True}, "faults.schedule[0].node: must be an integer"),
    ({"kind": "reboot", "start": 0}, "faults.schedule[0].node: missing key"),
    (
        {"kind": "reboot", "start": 0, "node": 1, "duration": -0.1},
        "faults.schedule[0].duration: must be >= 0, got -0.1",
    ),
    (
        {"kind": "driver_error", "start": 0, "node": 1, "code": 0},
        "faults.schedule[0].code: must be between 1 and 4294967295, got 0",
    ),
    (
        {"kind": "driver_error", "start": 0, "node": 1, "code": "DRV_FAULT"},
        "faults.schedule[0].code: must be an integer, got str",
    ),
    (
        {"kind": "bus_off", "start": 0, "error_frames": "yes"},
        "faults.schedule[0].error_frames: must be true or false, got 'yes'",
    ),
    (
        {"kind": "encoder_noise", "start": 0},
        "faults.schedule[0]: an encoder_noise fault needs angle_sigma, speed_sigma or counts_",
    ),
    (
        {"kind": "encoder_noise", "start": 0, "angle_sigma": -1},
        "faults.schedule[0].angle_sigma: must be >= 0, got -1.0",
    ),
    (
        {"kind": "encoder_noise", "start": 0, "counts_per_rev": 0},
        "faults.schedule[0].counts_per_rev: must be between 1 and",
    ),
    ({"kind": "torque_saturation", "start": 0}, "faults.schedule[0].limit: missing key"),
    (
        {"kind": "torque_saturation", "start": 0, "limit": -2},
        "faults.schedule[0].limit: must be >= 0",
    ),
    ({"kind": "motor_lag", "start": 0}, "faults.schedule[0].time_constant: missing key"),
    (
        {"kind": "motor_lag", "start": 0, "time_constant": 20},
        "faults.schedule[0].time_constant: must be between 0.0 and 10.0",
    ),
    ({"kind": "malformed", "start": 0, "rate": -5}, "faults.schedule[0].rate: must be between"),
    (
        {"kind": "model_mismatch", "start": 0},
        "faults.schedule[0]: a model_mismatch fault needs mass_scale, inertia_scale or cm_offset",
    ),
    (
        {"kind": "model_mismatch", "start": 0, "mass_scale": 0},
        "faults.schedule[0].mass_scale: must be between 0.05 and 20.0, got 0.0",
    ),
    (
        {"kind": "model_mismatch", "start": 0, "cm_offset": "far"},
        "faults.schedule[0].cm_offset: must be a number, got str 'far'",
    ),
    (
        {"kind": "malformed", "start": 0, "types": ["dlc", "junk"]},
        "faults.schedule[0].types: 'junk' is not one of dlc, nonfinite",
    ),
    ({"kind": "malformed", "start": 0, "types": []}, "faults.schedule[0].types: must be a non-e"),
]


@pytest.mark.parametrize(("faults", "message"), TOP)
def test_bad_faults_mapping_is_one_line(faults: Any, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse(faults, "robot.yaml", NODES)
    assert str(err.value) == f"robot.yaml: {message}" or str(err.value).startswith(
        f"robot.yaml: {message}"
    )
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(("bad", "message"), ENTRIES)
def test_bad_fault_entry_names_file_index_and_key(bad: Any, message: str) -> None:
    # The bad entry is the second one: the index in the message is its own.
    good = {"kind": "silent", "start": 0.5, "node": 0}
    with pytest.raises(ConfigError) as err:
        parse({"schedule": [good, bad]}, "f.yaml", NODES)
    text = str(err.value)
    assert text.startswith("f.yaml: " + message.replace("schedule[0]", "schedule[1]")), text
    assert "\n" not in text


def test_a_valid_schedule_gets_its_defaults_and_round_trips() -> None:
    plan = parse(
        {
            "seed": 3,
            "clock": "plant",
            "schedule": [
                {"kind": "frame_loss", "start": 1, "duration": 2},
                {"kind": "delay", "start": 0, "delay": 0.01, "nodes": [1]},
                {"kind": "reboot", "start": 2, "node": 1},
                {"kind": "driver_error", "start": 2, "node": 0, "code": 0x40},
                {"kind": "malformed", "start": 0},
                {"kind": "bus_off", "start": 4, "duration": 0.2},
            ],
        },
        "x.yaml",
        NODES,
    )
    assert plan.seed == 3 and plan.clock == "plant" and len(plan.faults) == 6
    loss, delay, reboot, error, bad, off = plan.faults
    assert loss.params == {"rate": 1.0, "burst": 1, "direction": "both", "nodes": None}
    assert loss.active(1.0) and loss.active(2.99) and not loss.active(3.0)
    assert not loss.active(None)
    assert delay.params["nodes"] == (1,) and delay.params["stamp"] == "arrival"
    assert delay.duration is None and delay.active(1e6)
    assert reboot.duration is None and error.params["code"] == 0x40
    assert bad.params["types"] == MALFORMED_TYPES and bad.params["rate"] == 100.0
    assert off.params["error_frames"] is True
    again = yaml.safe_load(dump(plan))["faults"]
    assert parse(again, "y.yaml", NODES).faults == plan.faults


def test_empty_and_absent_schedules_inject_nothing() -> None:
    assert not parse({"schedule": []}, "x", NODES)
    assert not parse({"schedule": None}, "x", NODES)
    assert not parse(None, "x", NODES)
    assert plan_of(config.load("rest")) == FaultPlan()


def _robot_with(tmp_path: Path, faults: Any) -> Path:
    data = yaml.safe_load(config.ROBOT_FILE.read_text())
    data["faults"] = faults
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_faults_in_the_robot_file(tmp_path: Path) -> None:
    path = _robot_with(tmp_path, {"seed": 2, "schedule": [{"kind": "silent", "start": 1,
                                                             "node": 1}]})
    cfg = config.load("rest", path)
    plan = plan_of(cfg)
    assert plan.seed == 2 and plan.faults[0].kind == "silent" and plan.source == str(path)
    assert "faults" not in config.public(cfg)  # bookkeeping, not a parameter
    bad = _robot_with(tmp_path, {"schedule": [{"kind": "silent", "start": 1, "node": 7}]})
    with pytest.raises(ConfigError) as err:
        config.load("rest", bad)
    assert str(err.value) == (
        f"{bad}: faults.schedule[0].node: 7 is not a configured node (configured: 0, 1)"
    )


def test_faults_file(tmp_path: Path) -> None:
    cfg = config.load("rest")
    path = tmp_path / "f.yaml"
    path.write_text("faults:\n  schedule:\n    - {kind: bus_off, start: 2, duration: 0.1}\n")
    assert load_file(path, cfg).faults[0].kind == "bus_off"
    for text, message in [
        ("robot: {}\nfaults: {schedule: []}\n", "robot: unknown key (a faults file holds faults:"),
        ("seed: 3\n", "seed: unknown key"),
        ("{}\n", "faults: missing key"),
        ("faults: [\n", "not valid YAML"),
        ("faults:\n  schedule:\n    - {kind: silent, start: 0, node: 0, rate: 1}\n",
         "faults.schedule[0].rate: unknown key for a silent fault"),
    ]:
        path.write_text(text)
        with pytest.raises(ConfigError) as err:
            load_file(path, cfg)
        assert str(err.value).startswith(f"{path}: ") and message in str(err.value), err.value
    with pytest.raises(ConfigError, match="no such file"):
        load_file(tmp_path / "missing.yaml", cfg)


@pytest.mark.parametrize("command", ["plant", "demo"])
def test_cli_refuses_a_bad_faults_file_in_one_line(tmp_path: Path, command: str, capsys) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("faults:\n  schedule:\n    - {kind: frame_loss, start: 0, rate: 7}\n")
    status = main([command, "--bus", "virtual:never-opened", "--case", "rest",
                   "--faults", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert err == [
        f"hil {command}: error: {path}: faults.schedule[0].rate: must be between 0.0 and 1.0, "
        "got 7.0"
    ]


def test_cli_plant_with_faults_reports_them(tmp_path: Path, capsys) -> None:
    import json

    path = tmp_path / "f.yaml"
    path.write_text(
        "faults:\n  clock: plant\n  schedule:\n"
        "    - {kind: silent, start: 0.1, duration: 0.1, node: 1}\n"
        "    - {kind: malformed, start: 0.0, rate: 200}\n"
    )
    status = main(["plant", "--bus", "virtual:plant-faults", "--case", "rest", "--duration",
                   "0.4", "--faults", str(path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert status == 0
    f = out["faults"]
    assert f["injected"] == 2 and [s["state"] for s in f["states"]] == ["done", "active"]
    assert f["counts"]["malformed.sent"] >= 40
    texts = [e["text"] for e in out["events"]]
    assert any("fault 0: silent (node 1) at plant time" in t for t in texts)
    assert any("fault 0: silent ends" in t for t in texts)


def test_cli_hil_plant_help_names_faults() -> None:
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "plant", "--help"],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert "--faults FILE.yaml" in proc.stdout


@pytest.mark.parametrize("path", sorted((ROOT / "config" / "faults").glob("*.yaml")),
                         ids=lambda p: p.name)
def test_the_example_faults_files_are_valid(path: Path) -> None:
    plan = load_file(path, config.load("rest"))
    assert plan.faults


def test_demo_hands_the_faults_to_a_plant_process() -> None:
    import argparse

    from hil.bridge.bus import BusSpec
    from hil.commands.demo import add_arguments, plant_command

    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["--case", "rest", "--faults", "f.yaml"])
    cmd = plant_command(args, BusSpec("socketcan", "vcan0", 500000))
    assert cmd[cmd.index("--faults") + 1] == "f.yaml"
    args = p.parse_args(["--case", "rest"])
    assert "--faults" not in plant_command(args, BusSpec("socketcan", "vcan0", 500000))
