"""The drive's control cycle stepped directly: no bus, no thread, a simulated clock.

The other end is the plant as a frame machine (:class:`hil.bridge.plant.Plant`): its frames
are stamped with the simulated time, as a bus stamps them on receipt, and come back to the
cycle through ``recv``.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable

import can
import pytest

from drivers.odrive import CMD_SET_INPUT_TORQUE, CMD_SET_INPUT_VEL
from hil import config
from hil.bridge.cycle import ARMING, STOP_SETTLE_MIN_S, ControlCycle, CycleRecord
from hil.bridge.plant import Plant
from hil.bridge.reactions import HOLD, RUN, STOP
from hil.simulate import simulate

SHORT = ["control.settle_time=0.2"]


class Rig:
    """A cycle and a plant on one simulated clock; ``mute`` drops a node's frames."""

    def __init__(self, case: str = "case1", overrides: list[str] | None = None,
                 robot: str | None = None, feedback_timeout: float = 0.025,
                 plant_setup: Callable[[Plant], None] | None = None) -> None:
        self.cfg = config.load(case, robot, [*SHORT, *(overrides or [])])
        self.now = 1000.0
        self.inbox: deque[can.Message] = deque()
        self.cycle = ControlCycle.from_config(
            self.cfg, self._recv, feedback_timeout=feedback_timeout, arm_timeout=0.5,
            wall=lambda: self.now,
        )
        self.plant = Plant.from_config(self.cfg)
        if plant_setup is not None:
            plant_setup(self.plant)
        self.mute: set[int] = set()
        self.dt = self.cycle.dt
        self._deliver(self.plant.advance(self.now))

    def _recv(self, timeout: float) -> can.Message | None:
        assert timeout == 0.0  # the cycle never blocks
        return self.inbox.popleft() if self.inbox else None

    def _deliver(self, frames: list[can.Message]) -> None:
        for f in frames:
            node = f.arbitration_id >> 5
            if node not in self.mute:
                self.inbox.append(f)

    def tick(self) -> tuple[list[can.Message], CycleRecord]:
        self.now += self.dt
        self._deliver(self.plant.advance(self.now))
        frames, record = self.cycle.step(self.now)
        for f in frames:
            self._deliver(self.plant.handle(f, self.now))
        return frames, record

    def run(self, limit: int = 10_000) -> list[tuple[list[can.Message], CycleRecord]]:
        out = []
        for _ in range(limit):
            out.append(self.tick())
            if out[-1][1].last:
                return out
        raise AssertionError("the run did not end")


def torque(frame: can.Message) -> float:
    """Set_Input_Torque's float32, little-endian, in bytes 0-3 (CAN Simple)."""
    return struct.unpack("<f", bytes(frame.data[:4]))[0]


def test_a_run_arms_then_follows_the_plan_like_the_offline_simulation() -> None:
    rig = Rig()
    steps = rig.run()
    verdicts = [r.verdict for _, r in steps]
    first_plan = verdicts.index(RUN)
    assert first_plan > 0 and set(verdicts[:first_plan]) == {ARMING}
    assert steps[first_plan][1].plan_start and steps[first_plan][1].j == 0
    assert rig.cycle.completed and rig.cycle.fault is None and steps[-1][1].last
    # Every plan cycle: one Set_Input_Torque per node (right node 1, left node 0) carrying the
    # commands the record names, in wheel units through the mount (direction, gear 1).
    for frames, record in steps[first_plan:]:
        torques = [f for f in frames if f.arbitration_id & 0x1F == CMD_SET_INPUT_TORQUE]
        assert [f.arbitration_id >> 5 for f in torques] == [1, 0]
        right, left = rig.cycle.wheels
        assert torque(torques[0]) == pytest.approx(right.mount.motor_torque(record.right),
                                                   rel=1e-6, abs=1e-6)
        assert torque(torques[1]) == pytest.approx(left.mount.motor_torque(record.left),
                                                   rel=1e-6, abs=1e-6)
    # Samples follow the grid one by one (no overruns on a simulated clock).
    js = [r.j for _, r in steps[first_plan:]]
    assert js == list(range(len(js)))
    assert len(js) == len(rig.cycle.rows)
    sim = simulate(rig.cfg)
    x, y = rig.plant.truth.state[:2]
    assert math.hypot(x - sim.state[0, -1], y - sim.state[1, -1]) < 0.005


def test_silent_node_is_held_then_stopped_with_zero_commands() -> None:
    rig = Rig(feedback_timeout=0.025)
    while rig.tick()[1].verdict != RUN:
        pass
    for _ in range(50):
        rig.tick()
    rig.mute.add(0)  # the left driver falls silent
    seen: list[tuple[list[can.Message], CycleRecord]] = []
    while not (seen and seen[-1][1].last):
        seen.append(rig.tick())
    verdicts = [r.verdict for _, r in seen]
    # The first muted cycle still had fresh frames; then held for hold_cycles (25 ms / 5 ms).
    assert verdicts[-1] == STOP and verdicts[-6:-1] == [HOLD] * 5
    held = [r for _, r in seen if r.verdict == HOLD]
    assert all((r.right, r.left) == (held[0].right, held[0].left) for r in held)
    frames, _ = seen[-1]
    zeros = [torque(f) for f in frames if f.arbitration_id & 0x1F == CMD_SET_INPUT_TORQUE]
    assert zeros == [0.0, 0.0]
    assert rig.cycle.fault is not None and str(rig.cycle.fault).startswith(
        "node 0 (left wheel, odrive): no feedback for 0.030 s")
    assert rig.cycle.fault.node_id == 0


def test_a_driver_that_never_arms_is_refused_after_the_timeout() -> None:
    rig = Rig()
    rig.mute.add(1)  # node 1 (right) never answers, not even with heartbeats
    steps = rig.run()
    assert all(r.verdict == ARMING for _, r in steps)
    elapsed = len(steps) * rig.dt
    assert 0.5 < elapsed <= 0.5 + 2 * rig.dt
    fault = rig.cycle.fault
    assert fault is not None and fault.node_id == 1 and "not in closed loop after 0.5 s" in str(
        fault)
    assert not rig.cycle.completed


def test_wheels_sampled_apart_are_brought_to_one_time() -> None:
    """Odometry skew correction: the older wheel's angle moved on by its speed."""
    rig = Rig(case="rest")
    while rig.tick()[1].verdict != RUN:
        pass
    cycle = rig.cycle
    right, left = (host.feedback for host in cycle.hosts)
    odo = cycle.odometry
    before = odo.state
    # Both wheels at 2 rad/s; the right sample 2 ms newer than the left one, the left angle
    # as it was then: at the right's time the left wheel had turned 2 * 0.002 rad more.
    base_r, base_l = cycle.odometry._right, cycle.odometry._left
    assert base_r is not None and base_l is not None
    right.angle, right.speed, right.stamp = base_r + 0.010, 2.0, rig.now + rig.dt
    left.angle, left.speed, left.stamp = base_l + 0.006, 2.0, rig.now + rig.dt - 0.002
    rig.now += rig.dt
    cycle.reactions.moved = True
    state, _ = cycle._estimate()
    r = odo.wheel_radius
    # Both wheels turned 0.010 rad: straight ahead by r * 0.010, no turn.
    assert odo.phi == pytest.approx(before[2], abs=1e-12)
    assert math.hypot(odo.x - before[0], odo.y - before[1]) == pytest.approx(r * 0.010, rel=1e-9)
    assert state[3] == pytest.approx(2.0 * r) and state[4] == pytest.approx(0.0, abs=1e-12)


def test_velocity_mode_and_cia402_sync_after_the_rpdos() -> None:
    rig = Rig(case="case1", robot="config/robot-cia402.yaml",
              overrides=["control.model=kinematic"])
    steps = rig.run()
    assert rig.cycle.completed, rig.cycle.fault
    plan = [(frames, r) for frames, r in steps if r.j >= 0]
    for frames, _ in plan:
        # RPDO1 of each drive (0x200 + node), then one SYNC (0x080), last.
        assert frames[-1].arbitration_id == 0x080 and len(frames[-1].data) == 0
        assert sum(f.arbitration_id == 0x080 for f in frames) == 1
        assert all(0x200 < f.arbitration_id < 0x280 for f in frames[:-1])


def test_odrive_velocity_frames_carry_the_commanded_speed() -> None:
    rig = Rig(overrides=["control.model=kinematic"])
    steps = rig.run()
    assert rig.cycle.completed
    right, left = rig.cycle.wheels
    for frames, record in steps:
        if record.j < 0:
            continue
        vel = [f for f in frames if f.arbitration_id & 0x1F == CMD_SET_INPUT_VEL]
        turns = [struct.unpack("<f", bytes(f.data[:4]))[0] for f in vel]
        expected = [right.mount.motor_turns_per_s(record.right),
                    left.mount.motor_turns_per_s(record.left)]
        assert turns == pytest.approx(expected, rel=1e-6, abs=1e-6)


def test_a_stop_mid_run_brings_the_truth_to_rest_within_the_deceleration_limit() -> None:
    rig = Rig(case="case1")
    while rig.tick()[1].verdict != RUN:
        pass
    for _ in range(round(3.0 / rig.dt)):  # 3 s into the parallel parking: moving
        rig.tick()
    assert abs(rig.plant.truth.state[3]) > 0.05
    stop = rig.cycle.request_stop(rig.now + rig.dt, "test")
    assert stop.plan is not None and stop.speed > 0.05
    steps = rig.run()
    assert stop.outcome == "at rest" and not rig.cycle.completed and rig.cycle.fault is None
    decel = rig.cfg["limits"]["stop_decel"]
    refs = [r.ref for _, r in steps]
    acc = [math.hypot(ref[2], ref[6]) for ref in refs]
    assert max(acc) <= max(decel, acc[0]) * (1 + 1e-6)
    # The reference comes to rest at the stop's end and stays; the robot (the plant's truth)
    # is at rest when the loop ends, within a few cycles of the reference.
    last = steps[-1][1]
    assert math.hypot(last.ref[1], last.ref[5]) < 1e-12
    v, w = rig.plant.truth.state[3:5]
    assert abs(v) < 2e-3 and abs(w) < 1e-2
    took = stop.ended_at - stop.requested_at
    assert stop.duration <= took <= stop.duration + STOP_SETTLE_MIN_S
    # The last cycle commands zero torque to both wheels; the samples continue the grid.
    zeros = [torque(f) for f in steps[-1][0] if f.arbitration_id & 0x1F == CMD_SET_INPUT_TORQUE]
    assert zeros == [0.0, 0.0]
    assert [r.j for _, r in steps] == list(range(stop.k, stop.k + len(steps)))


def test_a_second_request_changes_nothing_and_one_before_the_plan_ends_at_once() -> None:
    rig = Rig(case="case1")
    frames, record = rig.tick()
    assert record.verdict == ARMING
    stop = rig.cycle.request_stop(rig.now, "test")
    assert rig.cycle.request_stop(rig.now, "again") is stop and stop.plan is None
    frames, record = rig.tick()
    assert record.last and stop.outcome == "before the plan"
    # Zero commands to the drivers the arming has put in a mode.
    assert [torque(f) for f in frames
            if f.arbitration_id & 0x1F == CMD_SET_INPUT_TORQUE] == [0.0, 0.0]
