"""The drive's per-cycle reactions (hil.bridge.reactions) on a fake clock, without a bus."""

from __future__ import annotations

import errno

import can
import pytest

from drivers.base import WheelFeedback, WheelMount
from drivers.odrive import (
    CMD_GET_ENCODER_ESTIMATES,
    CMD_HEARTBEAT,
    OdriveHost,
    encode_encoder_estimates,
    encode_heartbeat,
    make_frame,
)
from hil.bridge.reactions import (
    EVENT_CAPACITY,
    HOLD,
    RUN,
    STOP,
    ZERO,
    Reactions,
    bus_gone,
    reboot_reason,
)
from hil.bridge.wheels import Wheel

DT = 0.005


class FakeHost:
    def __init__(self, node_id: int) -> None:
        self.node_id = node_id
        self.feedback = WheelFeedback(stamp=100.0, heartbeat_stamp=100.0, armed=True,
                                      state="CLOSED_LOOP_CONTROL")
        self.error: str | None = None
        self.armed_frames: list[str] = []
        self.mode: str | None = "torque"
        self.rebooted = False

    def is_armed(self) -> bool:
        return self.feedback.armed

    def set_state(self, state: str) -> None:
        """What the driver reports: armed in CLOSED_LOOP_CONTROL, disarmed in any other."""
        self.feedback.state = state
        self.feedback.armed = state == "CLOSED_LOOP_CONTROL"

    def fault(self) -> str | None:
        return self.error

    def arm_frames(self, mode: str) -> list[can.Message]:
        self.armed_frames.append(mode)
        return [can.Message(arbitration_id=self.node_id)]

    def rx_filters(self) -> list[dict[str, int | bool]]:
        return []


WHEELS = [Wheel("right", "odrive", 1, WheelMount(1), "0.6"),
          Wheel("left", "odrive", 0, WheelMount(-1), "0.6")]


class Stepped(Reactions):
    """Reactions whose cycle counts the frames received by ``received()`` and keeps the frames
    it returns in :attr:`sent`."""

    def __init__(self, *args, received=lambda: 0, **kw) -> None:
        super().__init__(*args, **kw)
        self.received = received
        self.sent: list[can.Message] = []

    def step(self, deadline: float) -> int:
        verdict, frames = self.cycle(deadline, self.received())
        self.sent += frames
        return verdict


def make(timeout: float = 0.025, **kw) -> tuple[Stepped, list[FakeHost], list[float], list]:
    hosts = [FakeHost(1), FakeHost(0)]
    wall = [100.0]
    sink: list = []
    # Frames received: as many as the wall clock's ticks (the bus is never quiet here).
    r = Stepped(WHEELS, hosts, DT, feedback_timeout=timeout, arm_timeout=0.2,
                wall=lambda: wall[0], received=lambda: round(wall[0] / DT),
                sink=lambda level, text, t: sink.append((level, text)), bus="virtual:x", **kw)
    return r, hosts, wall, sink


def fresh(hosts: list[FakeHost], wall: list[float], which=(0, 1)) -> None:
    for i in which:
        hosts[i].feedback.stamp = wall[0]


def tick(hosts: list[FakeHost], wall: list[float], which=(0, 1)) -> None:
    """One period of wall time, with fresh feedback from the hosts ``which``."""
    wall[0] += DT
    fresh(hosts, wall, which)


def test_fresh_feedback_runs_and_a_gap_holds_then_stops() -> None:
    r, hosts, wall, sink = make()
    assert r.hold_cycles == 5 and r.stale_cycles == 3  # 25 ms / 5 ms
    t = 0.0
    assert r.step(t) == RUN  # the cycle the drivers armed in
    for _ in range(3):
        t += DT
        tick(hosts, wall)
        assert r.step(t) == RUN and r.moved
    verdicts = []
    while True:  # node 1 falls silent
        t += DT
        tick(hosts, wall, (1,))
        v = r.step(t)
        verdicts.append(v)
        if v == STOP:
            break
    # Held for the cycles up to the timeout, then stopped naming the wheel.
    assert verdicts == [HOLD] * 5 + [STOP]
    assert r.stop_index == 0 and r.stop_why.startswith("no feedback for 0.030 s")
    assert "no frame from any node" not in r.stop_why
    assert r.counts["held_cycles"] == 5


def test_hold_cycles_below_the_timeout_stop_sooner() -> None:
    r, hosts, wall, sink = make(timeout=0.05, hold_cycles=2)
    t = 0.0
    assert r.step(t) == RUN
    out = []
    for _ in range(3):
        t += DT
        tick(hosts, wall, (0,))  # node 0 (left) falls silent
        out.append(r.step(t))
    assert out == [HOLD, HOLD, STOP]
    assert r.stop_index == 1
    assert r.stop_why == "no feedback for 0.015 s (3 cycles, bus.hold_cycles 2)"
    # A single missed cycle is held, and fresh feedback runs again.
    r, hosts, wall, _ = make(timeout=0.05, hold_cycles=1)
    r.step(0.0)
    wall[0] += DT
    assert r.step(DT) == HOLD
    tick(hosts, wall)
    assert r.step(2 * DT) == RUN


def test_feedback_old_by_its_timestamps_counts_as_stale() -> None:
    r, hosts, wall, _ = make()
    t = 0.0
    assert r.step(t) == RUN
    verdicts = []
    for _ in range(8):
        t += DT
        wall[0] += DT
        for host in hosts:
            host.feedback.stamp = wall[0] - 0.04  # new frames, each 40 ms old
        verdicts.append(r.step(t))
        if verdicts[-1] == STOP:
            break
    assert verdicts[-1] == STOP and HOLD in verdicts
    assert r.stop_why.startswith("feedback 0.040 s old by its bus timestamps")
    assert r.counts["old_feedback"] >= 4


def test_a_quiet_bus_is_said_so() -> None:
    rx = [0]
    hosts = [FakeHost(1), FakeHost(0)]
    r = Stepped(WHEELS, hosts, DT, feedback_timeout=0.025, arm_timeout=0.2,
                received=lambda: rx[0], wall=lambda: 100.0)
    t = 0.0
    r.step(t)
    while r.step(t := t + DT) != STOP:
        pass
    assert "no frame from any node for 0.030 s: bus-off, cabling or adapter?" in r.stop_why


def test_a_driver_error_stops_and_a_reboot_is_not_rearmed_by_default() -> None:
    r, hosts, wall, _ = make()
    r.step(0.0)
    hosts[1].set_state("IDLE")
    hosts[1].feedback.errors = ["DRV_FAULT"]
    hosts[1].error = "node 0: axis error 0x00000020 DRV_FAULT"
    tick(hosts, wall)
    assert r.step(DT) == STOP
    assert r.stop_index == 1 and r.stop_why == "left closed loop (state IDLE)"

    r, hosts, wall, _ = make()
    r.step(0.0)
    hosts[0].set_state("IDLE")  # no error: a reboot
    tick(hosts, wall)
    assert r.step(DT) == STOP and r.stop_index == 0
    assert r.stop_why == (
        "back in IDLE without an error (a reboot, or another node set it idle): not re-armed "
        "(bus.rearm_after_reboot is false)"
    )
    assert hosts[0].armed_frames == []


def test_a_rebooted_driver_is_rearmed_when_configured() -> None:
    r, hosts, wall, sink = make(rearm_after_reboot=True)
    r.step(0.0)
    hosts[0].set_state("IDLE")
    t = 0.0
    verdicts = []
    for k in range(10):
        t += DT
        tick(hosts, wall)
        if k == 6:
            hosts[0].set_state("CLOSED_LOOP_CONTROL")
        verdicts.append(r.step(t))
    assert verdicts == [ZERO] * 6 + [RUN] * 4
    assert hosts[0].armed_frames == ["torque"] and len(r.sent) == 1
    assert r.counts["rearms"] == 1
    assert "re-arming (bus.rearm_after_reboot)" in sink[0][1]
    assert "re-armed after 0.030 s" in sink[1][1]


def test_a_rearm_that_does_not_take_stops() -> None:
    r, hosts, wall, _ = make(rearm_after_reboot=True)
    r.step(0.0)
    hosts[0].set_state("IDLE")
    t = 0.0
    while (v := r.step(t := t + DT)) != STOP:
        tick(hosts, wall)
        assert v == ZERO
    assert r.stop_why == "rebooted and not back in closed loop within 0.2 s (state IDLE)"


def test_reboot_reason_of_real_hosts() -> None:
    host = OdriveHost(1, WheelMount(1))
    host.handle(make_frame(1, CMD_HEARTBEAT, encode_heartbeat(0, 1), timestamp=1.0))
    assert reboot_reason(host) is not None
    host.handle(make_frame(1, CMD_HEARTBEAT, encode_heartbeat(0x01000000, 1), timestamp=2.0))
    assert reboot_reason(host) is None  # the watchdog's error: not a reboot


def test_bus_gone_or_just_a_full_queue() -> None:
    assert bus_gone(can.CanOperationError("Failed to transmit: Network is down",
                                          errno.ENETDOWN)) is not None
    assert bus_gone(can.CanOperationError("Failed to transmit: No such device",
                                          errno.ENODEV)) is not None
    assert bus_gone(can.CanOperationError("Cannot operate on a closed bus")) is not None
    assert bus_gone(OSError(errno.EBADF, "Bad file descriptor")) == "Bad file descriptor"
    full = can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
    assert bus_gone(full) is None
    assert bus_gone(can.CanError("x")) is None


def test_send_failures_and_error_frames() -> None:
    r, _, _, sink = make()
    r.send_failed(can.CanOperationError("busy", errno.ENOBUFS))
    assert r.lost is None
    r.send_failed(can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN))
    assert r.step(0.0) == STOP and r.stop_index is None
    assert r.stop_text().startswith("bus virtual:x: send failed: Failed to transmit: Network is")
    r, _, _, _ = make()
    r.error_frame(can.Message(arbitration_id=0x004, is_error_frame=True))  # controller problem
    assert r.lost is None and r.counts["error_frames"] == 1
    r.error_frame(can.Message(arbitration_id=0x040, is_error_frame=True))
    assert r.step(0.0) == STOP and "bus-off reported by the CAN controller" in r.stop_why


def test_events_are_bounded() -> None:
    r, _, _, _ = make()
    for k in range(EVENT_CAPACITY + 10):
        r.event("info", f"e{k}")
    assert len(r.events) == EVENT_CAPACITY and r.events_dropped == 10
    assert r.summary()["events_dropped"] == 10


@pytest.mark.parametrize("what", ["encoder", "heartbeat"])
def test_odrive_host_drops_out_of_order_feedback(what: str) -> None:
    host = OdriveHost(1, WheelMount(1))
    if what == "encoder":
        def frame(pos: float, t: float) -> can.Message:
            return make_frame(1, CMD_GET_ENCODER_ESTIMATES, encode_encoder_estimates(pos, 0.0),
                              timestamp=t)
    else:
        def frame(pos: float, t: float) -> can.Message:
            return make_frame(1, CMD_HEARTBEAT, encode_heartbeat(0, int(pos)), timestamp=t)
    assert host.handle(frame(2.0, 10.0))
    assert not host.handle(frame(1.0, 9.99))  # older: dropped, counted
    assert host.rejected["out_of_order"] == 1
    assert host.handle(frame(8.0, 10.0))  # the same stamp (a duplicate): harmless
    assert host.handle(frame(3.0, 10.01))
    assert host.handle(frame(1.0, 5.0))  # a clock set back by 5 s is followed
    if what == "encoder":
        assert host.feedback.stamp == 5.0 and host.feedback.angle == pytest.approx(2 * 3.14159265
                                                                                    * 1.0)
    else:
        assert host.feedback.heartbeat_stamp == 5.0
