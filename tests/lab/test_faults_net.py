"""Fault scenarios over real UDP (offboard.lab.faults): vehicle and controller as subprocesses,
the lossy relay between them; each asserts what the vehicle ends in (its own
vehicle.jsonl) and how fast (HEARTBEATs tapped off the relay). Allowed end states: the safe
end modes (offboard.mavlink.modes.safe_end_modes: HOLD, LAND, RTL for PX4), landed and disarmed (or
never armed). The bundled PX4 flavour's offboard loss is PX4's: COM_OBL_RC_ACT 0 without
manual control falls back to AUTO.RTL (sim_bridge.autopilots.px4)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import pytest

from offboard.lab import faults as F

pytestmark = pytest.mark.network


def _allowed(oc: F.Outcome) -> None:
    assert oc.allowed, f"{oc.name}: vehicle ended {oc.end_state!r} (armed {oc.end_armed}, mode {oc.end_mode})"
    assert oc.vehicle_end, "the vehicle did not log its end (killed?)"
    for _, mode, _ in oc.vehicle_modes:
        assert mode in ("HOLD", "OFFBOARD", "LAND", "TAKEOFF", "RTL"), oc.vehicle_modes


SINGLE = {  # longest first; two at a time (four processes on this 2-core machine)
    "cut_5s": lambda d: F.cut(5.0, workdir=d),
    "setpoints_cut_5s": lambda d: F.setpoint_cut(5.0, workdir=d),
    "loss_30": lambda d: F.lossy(workdir=d),
    "cut_0.5s": lambda d: F.cut(0.5, stale_after_s=0.8, workdir=d),
    "motor": lambda d: F.motor(workdir=d),
    "telemetry_corrupt": lambda d: F.corrupt_telemetry(workdir=d),
    "reboot": lambda d: F.reboot(workdir=d),
    "second_vehicle": lambda d: F.second_vehicle(workdir=d),
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("faults")
    with ThreadPoolExecutor(max_workers=2) as ex:
        futs = {k: ex.submit(f, base / k) for k, f in SINGLE.items()}
    return {k: (f.exception() or f.result()) for k, f in futs.items()}


def _get(runs, name) -> F.Outcome:
    oc = runs[name]
    if isinstance(oc, BaseException):
        raise oc
    return oc


def test_cut_of_half_a_second_the_flight_continues(runs):
    """COM_OF_LOSS_T (1 s) > 0.5 s: the vehicle stays in OFFBOARD; with safety.stale_after_s
    0.8 s the controller rides the gap out and finishes the mission (the default 0.3 s would
    fail safe to LAND, also an allowed end)."""
    oc = _get(runs, 'cut_0.5s')
    _allowed(oc)
    assert oc.controller_rc == 0 and oc.exit_reason == "landed", oc.exit_reason
    assert oc.relay["up"]["cut"] > 50 and oc.relay["down"]["cut"] > 20
    assert oc.end_state == "disarmed" and oc.end_on_ground
    i_off = [m for _, m, _ in oc.vehicle_modes].index("OFFBOARD")
    assert [m for _, m, _ in oc.vehicle_modes[i_off + 1:]][:1] == ["LAND"], oc.vehicle_modes  # no failsafe HOLD
    assert oc.fig["pos_rmse_settled_m"] < 0.05


def _rtl_after_offboard(oc: F.Outcome) -> None:
    """PX4's fallback: RTL after COM_OF_LOSS_T, never a LAND asked for over it; once RTL has
    landed and disarmed, the user's mode (OFFBOARD) shows again, as on the real SITL."""
    rtl = oc.first_mode_after_fault("RTL")
    assert rtl is not None and rtl <= F.COM_OF_LOSS_T + F.HEARTBEAT_S + 0.3, oc.modes
    i_off = [m for _, m, _ in oc.vehicle_modes].index("OFFBOARD")
    after = oc.vehicle_modes[i_off + 1:]
    assert after[0][1] == "RTL" and "COM_OF_LOSS_T" in after[0][2], oc.vehicle_modes
    assert "LAND" not in [m for _, m, _ in after], oc.vehicle_modes


def test_cut_of_five_seconds_vehicle_returns_and_controller_fails_safe(runs):
    """The controller fails safe on stale telemetry and asks for LAND once (lost in the
    cut); PX4's own failsafe takes the vehicle to RTL, which lands it near home. With the
    link back the controller learns the mode before asking anything: RTL, or already
    landed and disarmed (RTL from 1 m takes about 4.5 s here)."""
    oc = _get(runs, 'cut_5s')
    _allowed(oc)
    assert oc.controller_rc == 1 and oc.exit_reason.startswith("telemetry stale"), oc.exit_reason
    assert oc.exit_reason.endswith(("; vehicle in AUTO.RTL, left to the autopilot", "; vehicle disarmed")), \
        oc.exit_reason
    _rtl_after_offboard(oc)
    assert oc.end_state == "disarmed" and oc.end_on_ground


def test_setpoints_cut_the_vehicles_rtl_ends_the_flight_without_a_fight(runs):
    oc = _get(runs, 'setpoints_cut_5s')
    _allowed(oc)
    assert oc.controller_rc == 1 and oc.exit_reason == (
        "the autopilot switched from OFFBOARD to AUTO.RTL; vehicle in AUTO.RTL, left to the autopilot"), oc.exit_reason
    _rtl_after_offboard(oc)


def test_thirty_percent_loss_with_duplicates_and_reordering(runs):
    """The flight completes; the bound: 30 % loss at 100 Hz telemetry and setpoints leaves
    ~70 Hz of fresh states, duplicates and swapped frames are dropped as out of order, and
    the controller's dt follows the vehicle's timestamps, so the hover error grows only by
    the extra sample delay (tens of ms at most, against a position loop of ~1 rad/s):
    well under 5 cm, ten times the loss-free figure (~5 mm)."""
    oc = _get(runs, 'loss_30')
    _allowed(oc)
    assert oc.controller_rc == 0 and oc.exit_reason == "landed", oc.exit_reason
    up, down = oc.relay["up"], oc.relay["down"]
    assert 0.25 < (up["dropped"] + down["dropped"]) / (up["received"] + down["received"]) < 0.35
    assert up["duplicated"] > 100 and up["reordered"] > 100
    assert oc.fig["loop"]["telemetry"]["out_of_order"] > 0
    assert oc.fig["pos_rmse_settled_m"] < 0.05


def test_corrupted_telemetry_is_rejected_and_the_flight_continues(runs):
    oc = _get(runs, 'telemetry_corrupt')
    _allowed(oc)
    assert oc.controller_rc == 0 and oc.exit_reason == "landed", oc.exit_reason
    tel = oc.fig["loop"]["telemetry"]
    inj = oc.extra["injected"]
    assert min(inj.values()) > 5
    # every corrupted frame was rejected (loopback loses none; the relay's own drop is 0)
    assert tel["non_finite"] >= inj["nan"] and tel["bad_quaternion"] >= inj["qnorm"]
    assert tel["out_of_order"] >= inj["backwards"] and tel["reboots"] == 0
    assert oc.fig["pos_rmse_settled_m"] < 0.05 and not oc.fig["nan"]


def test_second_vehicle_with_the_same_sysid_makes_the_controller_fail_safe(runs):
    oc = _get(runs, 'second_vehicle')
    _allowed(oc)
    assert oc.controller_rc == 1 and "second source" in oc.exit_reason, oc.exit_reason
    assert oc.fig["loop"]["second_source"] > 0
    assert "vehicle in LAND" in oc.exit_reason  # the failsafe went to the first vehicle, not the impostor
    assert not oc.extra["second_armed"]


def test_vehicle_reboot_in_flight_is_detected_and_the_controller_lands(runs):
    """Documented choice: a reboot ends the mission (fail safe to LAND), it is not re-run."""
    oc = _get(runs, 'reboot')
    _allowed(oc)
    assert oc.controller_rc == 1 and "rebooted" in oc.exit_reason, oc.exit_reason
    assert oc.fig["loop"]["telemetry"]["reboots"] >= 1
    assert oc.extra["detect_s"] is not None and oc.extra["detect_s"] < 0.5
    assert "vehicle in LAND" in oc.exit_reason and oc.end_state in ("LAND", "disarmed")


def test_weak_motor_is_detected_and_the_controller_lands(runs):
    oc = _get(runs, 'motor')
    _allowed(oc)
    assert oc.controller_rc == 1 and "sustained saturation" in oc.exit_reason, oc.exit_reason
    assert "vehicle in LAND" in oc.exit_reason


def test_ctrl_c_in_every_phase_of_the_mission(tmp_path):
    """SIGINT when each phase is announced (two runs at a time): the controller exits 130
    and the vehicle is in HOLD, LAND, landed and disarmed, or was never armed."""
    def one(phase):
        return F.sigint_at(phase, workdir=tmp_path / phase)

    with ThreadPoolExecutor(max_workers=2) as ex:
        outcomes = list(ex.map(one, F.MISSION_PHASES))
    for phase, oc in zip(F.MISSION_PHASES, outcomes):
        _allowed(oc)
        if phase in ("LAND", "DISARM") and (not oc.fig or oc.exit_reason == "landed"):
            # the signal came as the flight ended (DISARM lasts one HEARTBEAT or less): past the
            # loop, Ctrl-C just stops the program (130, the flight "landed" and says it was
            # interrupted), or it came after the result was out (0)
            assert oc.controller_rc in (0, 130) and oc.end_state in ("LAND", "disarmed"), (phase, oc.exit_reason)
            # a summary that says interrupted comes with exit 130; a signal that arrives after the
            # summary was written also exits 130, with a summary that could not know of it
            assert not oc.fig or not oc.fig["interrupted"] or oc.controller_rc == 130, (phase, oc.controller_rc)
            continue
        assert oc.controller_rc == 130, (phase, oc.controller_rc, oc.exit_reason)
        if phase in ("WAIT_ESTIMATE", "STREAM_WARMUP", "TAKEOFF", "FLY"):  # phases that last long enough to hit
            assert oc.phases_at_fault == phase, (phase, oc.fig.get("phases"))
        assert oc.exit_reason.startswith("interrupted (SIGINT)"), (phase, oc.exit_reason)
        if phase in ("TAKEOFF", "FLY"):  # in the air: it commanded LAND before exiting
            assert "vehicle in LAND" in oc.exit_reason and oc.end_state in ("LAND", "disarmed"), oc.exit_reason
