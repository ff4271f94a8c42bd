"""MAVSDK 4.1 (``mavsdk.asyncio``, docs/autopilots.md) flies the bundled vehicle over UDP:
find the system, read position and attitude, arm, attitude-rate setpoint, offboard start,
see it climb, stop."""

from __future__ import annotations

import asyncio
import time

import pytest

pytestmark = pytest.mark.network

try:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import AttitudeRate, OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    _IMPORT_ERROR = None
except Exception as exc:  # noqa: BLE001 - any import failure of the binary package
    _IMPORT_ERROR = exc


async def _poll(get, cond, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while True:
        value = await get()
        if cond(value):
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"condition not met within {timeout_s} s (last {value})")
        await asyncio.sleep(0.05)


async def _fly(port: int) -> dict:
    out = {}
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "no autopilot discovered"
        tel = TelemetryAsync(system)
        pos = await _poll(tel.position, lambda p: abs(p.latitude_deg) > 1.0, 10.0)
        out["lat"], out["alt0"] = pos.latitude_deg, pos.relative_altitude_m
        q = await _poll(tel.attitude_quaternion, lambda a: abs(a.w) > 0.5, 5.0)
        out["q_w"] = q.w
        await ActionAsync(system).arm()
        off = OffboardAsync(system)
        await off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.8))  # deg/s, thrust 0..1
        await off.start()
        pos = await _poll(tel.position, lambda p: p.relative_altitude_m > 1.0, 15.0)
        out["alt1"] = pos.relative_altitude_m
        await off.stop()
    return out


def test_mavsdk_flies_the_bundled_vehicle(sim_vehicle):
    if _IMPORT_ERROR is not None:
        pytest.skip(f"mavsdk cannot be imported: {_IMPORT_ERROR}")
    v = sim_vehicle(speed=1.0)
    out = asyncio.run(asyncio.wait_for(_fly(v.port), 60.0))
    assert out["lat"] == pytest.approx(47.397742, abs=1e-5)
    assert abs(out["alt0"]) < 0.1 and out["q_w"] == pytest.approx(1.0, abs=1e-3)
    assert out["alt1"] > 1.0
    v.stop()
    modes = [r["data"]["new"] for r in v.jsonl() if r["type"] == "event" and r["kind"] == "mode"]
    assert modes[:2] == ["OFFBOARD", "HOLD"]  # MAVSDK's offboard.stop() switches to Hold
