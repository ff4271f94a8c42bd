"""The bundled vehicle without its MAVLink face: the paper's plant flown by the emulated
autopilot, stepped on a simulated clock (pure: no sockets, no wall clock).

The physics runs at ``sim.physics_rate_hz`` (RK4, ``sim_bridge.physics.dynamics.Plant``, the same
model and the same scenario as ``offboard simulate``); the autopilot runs every
``div`` physics steps (default 250 Hz, PX4's attitude loop rate) and its output is held in
between, like a zero-order hold on a real flight controller's output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from offboard.core.allocation import Mixer
from offboard.core.params import Config
from sim_bridge.autopilots.autopilot import Actuation, ActuatorSetpoint, Autopilot, Event, Flavour, StateIn
from sim_bridge.physics.plant import make_plant
from sim_bridge.physics.dynamics import Truth


@dataclass(frozen=True)
class Fault:
    """A fault injected at simulated time ``t_s`` (``sim-vehicle --fault``).

    - ``reboot``: the autopilot restarts in the air: its boot clock (the timestamps it
      sends) starts again from 0, the mode resets to HOLD (PX4) / LOITER (ArduPilot, whose
      real boot mode STABILIZE would drop it) with the position held where it is, setpoints
      are forgotten. It stays armed (an in-air restart; a real one
      would drop the vehicle, which shows nothing about the controller).
    - ``motor``: rotor ``rotor`` (0..3, PX4 order) can reach only ``scale`` times its maximum
      speed from then on (thrust scales with speed squared).
    """

    kind: str  # "reboot" | "motor"
    t_s: float
    rotor: int = 0
    scale: float = 1.0


class SimVehicle:
    def __init__(self, cfg: Config, flavour: Flavour = "px4", sysid: int = 1, compid: int = 1,
                 control_rate_hz: float = 250.0, firmware: Optional[str] = None):
        """``firmware``: the ArduCopter version the ArduPilot flavour emulates
        (``sim_bridge.autopilots.ardupilot.Firmware.parse``, default 4.7.0-dev); PX4 takes none."""
        self.cfg = cfg
        self.plant = make_plant(cfg)
        if flavour == "ardupilot":
            from sim_bridge.autopilots.ardupilot import ArduCopter, Firmware
            self.ap: Autopilot = ArduCopter(cfg.vehicle, cfg.gravity_m_s2, cfg.sim.motors, sysid, compid,
                                            Firmware.parse(firmware))
        elif firmware is not None:
            raise ValueError("a firmware version is an ArduPilot-flavour option")
        else:
            self.ap = Autopilot(flavour, cfg.vehicle, cfg.gravity_m_s2, cfg.sim.motors, sysid, compid)
        if self.ap.mixer is not None and cfg.sim.mixer != self.ap.mixer.mode:
            self.ap.mixer = Mixer(cfg.vehicle, cfg.sim.mixer)
        self.dt = 1.0 / cfg.sim.physics_rate_hz
        self.div = max(1, int(round(cfg.sim.physics_rate_hz / control_rate_hz)))
        self.k = 0
        self.actuation = Actuation(0.0, np.zeros(3), None)
        self.acc_ned_m_s2 = np.zeros(3)
        self._applied_actuator: Optional[ActuatorSetpoint] = None
        self.events: list[Event] = []
        self.faults: list[Fault] = []
        self.boot_t0 = 0.0  # simulated time of the last (re)boot: timestamps count from here
        self.rotor_scale = np.ones(4)

    @property
    def t(self) -> float:
        """Simulated time since the process started [s] (k * dt, free of float drift)."""
        return self.k * self.dt

    @property
    def t_boot(self) -> float:
        """Simulated time since the autopilot last booted [s]: what its timestamps carry."""
        return self.t - self.boot_t0

    def _apply_faults(self) -> None:
        due = [f for f in self.faults if f.t_s <= self.t]
        if not due:
            return
        self.faults = [f for f in self.faults if f.t_s > self.t]
        for f in due:
            if f.kind == "reboot":
                self.boot_t0 = self.t
                self.ap.reboot(self.t, self.state_in())
            elif f.kind == "motor":
                self.rotor_scale[f.rotor] = f.scale
                self.events.append(Event(self.t, "fault", f"rotor {f.rotor} limited to {f.scale:g} of its max speed",
                                         {"rotor": f.rotor, "scale": f.scale}))

    def truth(self) -> Truth:
        return self.plant.truth()

    def state_in(self) -> StateIn:
        x = self.plant.x
        return StateIn(self.t, np.array(x[0:3]), np.array(x[3:6]), np.array(x[6:10]), np.array(x[10:13]),
                       self.plant.on_ground)

    def step(self) -> None:
        """One physics step; the autopilot first when its tick is due."""
        if self.faults:
            self._apply_faults()
        if self.k % self.div == 0:
            act = self.ap.update(self.state_in(), self.dt * self.div)
            self.actuation = act
            if act.rotor_cmd_rad_s is not None:
                cmd = act.rotor_cmd_rad_s
                if (self.rotor_scale < 1.0).any():  # a weakened rotor: its speed is capped
                    cmd = np.minimum(cmd, self.rotor_scale * self.cfg.vehicle.rotor_speed_max_rad_s)
                self.plant.set_input(cmd)
            else:
                self.plant.set_input((act.thrust_n, *act.torque_frd_nm))
            sp = self.ap.actuator_sp
            if sp is not None and sp is not self._applied_actuator and self.ap.armed and self.ap.offboard_mode_active:
                self._applied_actuator = sp
                self.events.append(Event(self.t, "input", "actuator setpoint applied",
                                         {"controls": [*map(float, sp.torque_norm), sp.thrust_norm],
                                          "thrust_n": act.thrust_n, "torque_nm": [*map(float, act.torque_frd_nm)],
                                          "k": self.k, "plant_t": self.plant.t, "x": list(self.plant.x)}))
        v0 = self.plant.x[3:6]
        self.plant.step(self.dt)
        self.k += 1
        v1 = self.plant.x[3:6]
        self.acc_ned_m_s2 = np.array([(b - a) / self.dt for a, b in zip(v0, v1)])

    def drain_events(self) -> list[Event]:
        ev = self.events + self.ap.drain_events()
        self.events = []
        ev.sort(key=lambda e: e.t_s)
        return ev

    def finite(self) -> bool:
        return all(math.isfinite(v) for v in self.plant.x)
