"""What a controller is to the rest of the package: the simulator, ``offboard fly`` and
``offboard compare`` drive every controller, ours and the baselines alike (and a user's own,
``controller.law: module:Class``), through these four members and nothing else.

- ``name``: the row name in tables and summaries.
- ``reset()``: forget the flight (integrators, filters, adaptive estimates at their start).
- ``update(state, ref, dt_s, *, hold=False) -> ControlOutput``: one step of the full loop
  (position and attitude) on the vehicle's state and the reference; ``dt_s`` is the time since
  the previous step (0 on the first). ``hold``: the vehicle still stands on the ground during a
  take-off, before it has lifted off: the thrust of the output is sent (with a level attitude
  and no rates), and nothing may wind up against the ground.
- ``update_attitude(state, q_d, w_d, w_d_dot, thrust_n, dt_s) -> ControlOutput``: the attitude
  part alone, tracking a given attitude (the flips and the attitude-only scenarios).

A ControlOutput with ``valid`` False is never sent (a non-finite input). With ``output: rates``
the loop sends ``rate_cmd_frd_rad_s`` and ``thrust_norm``; ``attitude`` sends ``q_d_wxyz`` and
``w_d_frd_rad_s`` as the feed-forward; ``torque`` sends ``torque_frd_nm``. Pure: no I/O, no clock.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from offboard.core.types import ControlOutput, Reference, VehicleState

MEMBERS = ("name", "reset", "update", "update_attitude")


@runtime_checkable
class Controller(Protocol):
    name: str

    def reset(self) -> None: ...

    def update(self, state: VehicleState, ref: Reference, dt_s: float, *, hold: bool = False) -> ControlOutput: ...

    def update_attitude(self, state: VehicleState, q_d, w_d, w_d_dot, thrust_n: float,
                        dt_s: float) -> ControlOutput: ...


def missing_members(obj, members: tuple[str, ...] = MEMBERS) -> list[str]:
    """Those of ``members`` (of ``Controller``) that ``obj`` lacks (a name that is not a
    string, a method that is not callable); empty when it has them all."""
    missing = []
    for member in members:
        value = getattr(obj, member, None)
        if member == "name":
            if not isinstance(value, str) or not value:
                missing.append("name (a non-empty str)")
        elif not callable(value):
            missing.append(f"{member}()")
    return missing
