"""The public Python API of ``offboard`` (docs/architecture.md): every exported name resolves,
and the example of the docs flies the cascade one step against scipy's rotation of b3."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import offboard

from conftest import REPO


def test_every_exported_name_resolves():
    for name in offboard.__all__:
        assert getattr(offboard, name) is not None, name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        offboard.nope  # noqa: B018


def test_the_docs_example_runs_and_hovers_with_the_weight():
    text = (REPO / "docs" / "architecture.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    ns: dict = {}
    exec(compile(code.replace('"config/default.yaml"', repr(str(REPO / "config" / "default.yaml"))), "docs", "exec"), ns)
    out, cfg = ns["out"], ns["cfg"]
    assert np.isfinite(out.thrust_n) and np.all(np.isfinite(out.torque_frd_nm))
    # thrust along the desired body z: R(q_d) e3 must point along -f/|f| (up), i.e. body z down
    b3 = Rotation.from_quat(np.roll(out.q_d_wxyz, -1)).apply([0.0, 0.0, 1.0])
    assert b3[2] > 0.5  # body z points down in NED while hovering or climbing
    assert 0.3 * cfg.vehicle.mass_kg * 9.8 < out.thrust_n < 3.0 * cfg.vehicle.mass_kg * 9.8


def test_mixer_from_the_api_reproduces_the_wrench():
    cfg = offboard.load_config(REPO / "config" / "default.yaml")
    mix = offboard.Mixer(cfg.vehicle)
    a = mix.allocate(cfg.vehicle.mass_kg * 9.8, np.array([0.1, -0.05, 0.01]))
    assert not a.saturated
    np.testing.assert_allclose(a.wrench, [cfg.vehicle.mass_kg * 9.8, 0.1, -0.05, 0.01], atol=1e-9)


def test_version_is_the_package_metadata():
    from importlib import metadata

    assert offboard.__version__ == metadata.version("offboard-aftsmc")
