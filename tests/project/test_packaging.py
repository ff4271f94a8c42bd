"""A plain (not editable) install: the wheel, installed in a fresh venv outside the
repository, runs `offboard simulate` and `offboard demo` from an empty folder with the
presets it ships (offboard.presets is the repository's config/)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import zipfile

import pytest

from conftest import REPO


@pytest.mark.slow
@pytest.mark.network
def test_wheel_installs_and_runs_from_an_empty_folder(tmp_path):
    wheels = tmp_path / "wheels"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(REPO)],
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr[-2000:]
    (wheel,) = wheels.glob("offboard_aftsmc-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for member in ("offboard/control/cascade.py", "offboard/presets/default.yaml",
                   "offboard/presets/vehicles/paper_3kg.yaml", "offboard/presets/scenarios.yaml",
                   "offboard/presets/tune/px4_cascade.yaml",
                   "sim_bridge/autopilots/ardupilot.py"):
        assert member in names, member
    venv = tmp_path / "v"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    site = subprocess.run([str(venv / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    # the wheel itself, unpacked into the fresh venv; its dependencies (numpy, pymavlink, ...)
    # from this environment's site-packages on PYTHONPATH, so the test needs no download
    zipfile.ZipFile(wheel).extractall(site)
    here = sysconfig.get_paths()["purelib"]
    env = {**os.environ, "PYTHONPATH": here}
    empty = tmp_path / "empty"
    empty.mkdir()
    py = str(venv / "bin" / "python")
    where = subprocess.run([py, "-c", "import offboard; print(offboard.__file__)"], cwd=empty, env=env,
                           capture_output=True, text=True, check=True).stdout
    assert where.startswith(site), where  # the installed copy, not the repository
    sim = subprocess.run([py, "-m", "offboard", "simulate", "--duration", "5", "--json"], cwd=empty, env=env,
                         capture_output=True, text=True, timeout=300)
    assert sim.returncode == 0, sim.stderr[-2000:]
    assert json.loads(sim.stdout)["sim_s"] == pytest.approx(5.0, abs=0.01)
    demo = subprocess.run([py, "-m", "offboard", "demo", "--duration", "10", "--json", "--realtime", "off",
                           "--out", str(empty / "out")], cwd=empty, env=env, capture_output=True, text=True,
                          timeout=300)
    assert demo.returncode == 0, demo.stderr[-2000:]
    fig = json.loads(demo.stdout)
    assert fig["accepted"] and fig["exit_reason"] == "landed"
    assert (empty / "out" / "flight.csv").is_file()
