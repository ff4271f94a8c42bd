"""`offboard gains`: the gains a config flies with, beside the vehicle rule's."""

from __future__ import annotations

import json

from offboard.cli.common import EXIT_OK, resolve_config
from offboard.config import load_config


def gains_report(cfg) -> dict:
    """The vehicle rule's inputs and numbers (offboard.control.vehicle_gains) beside the gains
    the config really uses (a key set in a preset or with --set wins over the rule)."""
    from offboard.control.attitude import manifold_bandwidth_rad_s
    from offboard.control.vehicle_gains import AUTO_KEYS, vehicle_gains

    c = cfg.controller
    rule = vehicle_gains(cfg.vehicle, cfg.gravity_m_s2,
                         c.rate_loop_bandwidth_rad_s if c.output in ("rates", "attitude") else None,
                         c.rate_hz, float(min(cfg.attitude.K_hat0)))
    used = {sec: {k: (list(v) if isinstance(v, tuple) else v) for k in keys
                  for v in [getattr(getattr(cfg, sec), "lambda_" if k == "lambda" else k)]}
            for sec, keys in AUTO_KEYS.items()}
    return {"vehicle": cfg.vehicle.name, "output": c.output, "rule": rule, "used": used,
            "manifold_bandwidth_rad_s": round(manifold_bandwidth_rad_s(cfg.attitude), 3)}


def cmd_gains(args) -> int:
    rep = gains_report(load_config(resolve_config(args.config), args.overrides))
    if args.json:
        print(json.dumps(rep))
        return EXIT_OK
    inp = rep["rule"]["inputs"]
    print(f"  vehicle {rep['vehicle']}, output {rep['output']}")
    for k, v in inp.items():
        print(f"  {k:<32} {v}")
    print(f"  {'key':<32} {'rule':<24} used")
    for sec in ("attitude", "position"):
        for k, v in rep["rule"][sec].items():
            print(f"  {sec + '.' + k:<32} {str(v):<24} {rep['used'][sec][k]}")
    print(f"  {'manifold bandwidth (used)':<32} {rep['manifold_bandwidth_rad_s']} rad/s")
    return EXIT_OK
