"""offboard.flight.pacing: the loop's ticks at rate_hz of the vehicle's time, whatever the vehicle's
speed against real time (ArduPilot SITL --speedup K in lockstep)."""

from __future__ import annotations

import pytest

from offboard.flight.timing import Scheduler
from offboard.flight.pacing import VehiclePacedClock


class PacedVehicle:
    """A wall clock and a vehicle that sends its time every ``sample_s`` of vehicle time,
    running ``speed`` times real time (vehicle time starts at 1000 s: any boot time)."""

    def __init__(self, speed: float, sample_s: float = 0.01, t0_vehicle_s: float = 1000.0) -> None:
        self.wall_s = 0.0
        self.speed, self.sample_s, self.t0 = speed, sample_s, t0_vehicle_s
        self.sent = 0  # samples delivered
        self.stalled_after_s = None  # vehicle time at which it stops sending

    def wall(self) -> float:
        return self.wall_s

    def vehicle_now(self) -> float:
        return self.t0 + self.speed * self.wall_s

    def deliver(self, pace: VehiclePacedClock) -> None:
        """Hand over every sample whose vehicle time has passed (at its own arrival time)."""
        while True:
            t_next = self.t0 + self.sent * self.sample_s
            if t_next > self.vehicle_now():
                return
            if self.stalled_after_s is not None and t_next > self.stalled_after_s:
                return
            pace.observe(t_next, (t_next - self.t0) / self.speed)
            self.sent += 1


def run(speed: float, vehicle_s: float, period_s: float = 0.01, stall_after_s=None) -> tuple[int, int, PacedVehicle]:
    """Ticks of a Scheduler on the paced clock over ``vehicle_s`` of vehicle time; (ticks, missed)."""
    v = PacedVehicle(speed)
    v.stalled_after_s = stall_after_s
    pace = VehiclePacedClock(v.wall, period_s, 0.2)

    def sleep(seconds: float) -> None:  # the link's wait: 1 us to 1 ms here, woken by nothing
        v.wall_s += min(max(pace.to_wall_s(seconds), 1e-6), 0.001)
        v.deliver(pace)

    v.deliver(pace)
    sched = Scheduler(period_s, pace, sleep)
    ticks = 0
    end_wall = vehicle_s / speed
    while v.wall_s < end_wall:
        sched.wait()
        ticks += 1
    return ticks, sched.missed, v


@pytest.mark.parametrize("speed", [0.25, 1.0, 4.0, 10.0])
def test_ticks_per_vehicle_second_do_not_depend_on_the_speedup(speed):
    ticks, missed, v = run(speed, 5.0)
    assert v.sent > 450  # the vehicle really sent its 5 s
    assert abs(ticks - 500) <= 3 and missed == 0, (ticks, missed)
    # on the wall clock instead, the same vehicle time would have had 500 / speed ticks


def test_wall_clock_ticks_scale_with_the_speedup():
    """What the paced clock fixes: a Scheduler on the wall clock over 5 s of a 4x vehicle."""
    v = PacedVehicle(4.0)
    sched = Scheduler(0.01, v.wall, lambda s: setattr(v, "wall_s", v.wall_s + min(max(s, 1e-6), 0.001)))
    ticks = 0
    while v.wall_s < 5.0 / 4.0:
        sched.wait()
        ticks += 1
    assert abs(ticks - 125) <= 2


def test_no_jump_at_the_first_sample_and_never_back():
    wall = [5.0]
    pace = VehiclePacedClock(lambda: wall[0], 0.01, 0.2)
    wall[0] = 5.3
    assert pace() == pytest.approx(0.3)  # wall time since construction before any sample
    pace.observe(123.0)
    assert pace() == pytest.approx(0.3)  # continuous at the handover
    wall[0] = 5.305
    assert pace() == pytest.approx(0.305)
    wall[0] = 5.35  # samples keep coming but the newest is old: at most lead_s ahead of it
    pace.observe(123.001, 5.301)
    assert pace() == pytest.approx(0.3 + 0.001 + 0.01)
    before = pace()
    pace.observe(122.0, 5.36)  # older timestamp: ignored, and the clock never goes back
    wall[0] = 5.36
    assert pace() >= before


def test_a_stalled_vehicle_does_not_stop_the_loop():
    """No sample after vehicle time 1002 s: after stall_s of wall time the ticks run on at the
    measured speed, so the loop's stale watch (local clock) still gets its cycles."""
    ticks, _missed, v = run(2.0, 6.0, stall_after_s=1002.0)
    assert v.sent == 201
    assert ticks > 550  # 200 before the stall; about 100 per vehicle second after it


def test_bad_arguments():
    with pytest.raises(ValueError, match="lead_s"):
        VehiclePacedClock(lambda: 0.0, 0.0, 0.2)


@pytest.mark.parametrize("args, msg", [
    (["--autopilot", "px4", "--speedup", "2"], "--speedup: only with --autopilot ardupilot-sitl"),
    (["--autopilot", "ardupilot-sitl", "--speedup", "0"], "--speedup 0: must be > 0"),
    (["--autopilot", "ardupilot-sitl", "--speedup", "nan"], "--speedup nan: must be > 0"),
])
def test_demo_speedup_bad_input(args, msg, tmp_path):
    import subprocess
    import sys

    from conftest import REPO

    r = subprocess.run([sys.executable, "-m", "offboard", "demo", *args, "--out", str(tmp_path / "o")], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.strip() == f"offboard: error: {msg}" and "Traceback" not in r.stderr


def test_controller_clock_key():
    from conftest import REPO
    from offboard.config import ConfigError, load_config

    assert load_config(REPO / "config" / "default.yaml", []).controller.clock == "wall"
    assert load_config(REPO / "config" / "default.yaml", ["controller.clock=vehicle"]).controller.clock == "vehicle"
    with pytest.raises(ConfigError, match="controller.clock"):
        load_config(REPO / "config" / "default.yaml", ["controller.clock=gps"])
