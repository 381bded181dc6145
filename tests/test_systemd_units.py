"""Every systemd unit in deploy/systemd/ passes ``systemd-analyze verify``, and says what the issue asks.

``verify`` checks that the command a unit runs exists, so the units are verified as installed: rendered
for this checkout's virtual environment (the same rendering ``vnav deploy install`` does). CI installs
systemd for it (``apt-get install -y systemd``); where ``systemd-analyze`` is absent the check is skipped.
"""

from __future__ import annotations

import configparser
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from vnav.common.processes import EITHER, PROCESSES, ROBOT, SIMULATION, VIEWER, WORKSTATION
from vnav.tools import deploy

UNITS = sorted((deploy.DEPLOY / "systemd").glob("vnav-*"))
SERVICES = [u for u in UNITS if u.suffix == ".service"]
# From the table of processes: every process but the simulator's stand-in runs as a unit; the robot's target
# pulls in the robot's processes, the workstation's the workstation's and those that run on either.
DEPLOYED = [p.name for p in PROCESSES if p.host not in (SIMULATION, VIEWER)]  # a viewer's are started by hand
ON_ROBOT = {p.name for p in PROCESSES if p.host == ROBOT}
ON_WORKSTATION = {p.name for p in PROCESSES if p.host in (WORKSTATION, EITHER)}


def parse(path: Path) -> configparser.RawConfigParser:
    cp = configparser.RawConfigParser(strict=False, delimiters=("=",), comment_prefixes=("#", ";"))
    cp.optionxform = str  # keys are case-sensitive
    cp.read_string(path.read_text())
    return cp


def multi(path: Path, section: str, key: str) -> list[str]:
    """All values of a key that may repeat (configparser keeps only the last)."""
    out, cur = [], None
    for line in path.read_text().splitlines():
        line = line.strip()
        if line.startswith("["):
            cur = line.strip("[]")
        elif cur == section and line.startswith(key + "="):
            out.append(line.split("=", 1)[1])
    return out


def test_one_unit_per_process_and_both_targets():
    names = {u.name for u in UNITS}
    assert names == {f"vnav-{p}.service" for p in DEPLOYED} | {"vnav-robot.target", "vnav-workstation.target"}
    robot = parse(deploy.DEPLOY / "systemd" / "vnav-robot.target")["Unit"]["Wants"].split()
    ws = parse(deploy.DEPLOY / "systemd" / "vnav-workstation.target")["Unit"]["Wants"].split()
    assert set(robot) == {f"vnav-{p}.service" for p in ON_ROBOT}
    assert set(ws) == {f"vnav-{p}.service" for p in ON_WORKSTATION}
    assert ON_ROBOT >= {"router", "camera", "vp", "servo", "base", "mission"}  # the robot keeps its footing
    # what the installer installs per role is what the targets pull in (plus, on the robot, the processes
    # that run on either, optional there)
    either = {f"vnav-{p.name}.service" for p in PROCESSES if p.host == EITHER}
    assert {f"vnav-{n}.service" for n in deploy.UNITS["robot"]} == set(robot) | either
    assert {f"vnav-{n}.service" for n in deploy.UNITS["workstation"]} == set(ws)


@pytest.mark.parametrize("unit", SERVICES, ids=lambda p: p.name)
def test_service_is_notify_watched_unprivileged_and_hardened(unit):
    s = parse(unit)["Service"]
    name = unit.stem.removeprefix("vnav-")
    assert s["Type"] == "notify"
    assert int(s["WatchdogSec"]) > 0
    assert s["Restart"] == "on-failure"
    assert s["User"] == "vnav" and s["Group"] == "vnav"
    assert s["ExecStart"].split()[:3] == [f"{deploy.OPT_VENV}/bin/vnav", "run", name]
    assert "--profile" in s["ExecStart"]
    for key, value in [
        ("NoNewPrivileges", "yes"),
        ("ProtectSystem", "strict"),
        ("PrivateTmp", "yes"),
        ("ProtectHome", "yes"),
        ("CapabilityBoundingSet", ""),
    ]:
        assert s.get(key) == value, key
    groups = s.get("SupplementaryGroups", "").split()
    # devices only through their groups: the camera sees video devices, the base serial ports, no one else
    if name == "camera":
        assert groups == ["video"] and s["DevicePolicy"] == "closed"
        assert multi(unit, "Service", "DeviceAllow") == ["char-video4linux rw"]
    elif name == "base":
        assert groups == ["dialout"] and s["DevicePolicy"] == "closed"
        assert all(d.startswith("char-tty") for d in multi(unit, "Service", "DeviceAllow"))
    else:
        assert groups == [] and s["PrivateDevices"] == "yes"
    # only the recorder writes, and only its recordings folder
    rw = s.get("ReadWritePaths", "")
    assert rw == (deploy.RECORDINGS if name == "recorder" else "")
    # the vp process alone has a cache: numba's compiled kernels, where the read-only venv cannot hold them
    if name == "vp":
        assert s["CacheDirectory"] == "vnav"
        assert deploy.unit_environment("vp")["NUMBA_CACHE_DIR"].startswith("/var/cache/vnav/")
    else:
        assert "CacheDirectory" not in s


def _render_all(dest: Path) -> list[Path]:
    layout = deploy.Layout(venv=str(Path(sys.executable).parent.parent))
    out = []
    for u in UNITS:
        p = dest / u.name
        p.write_text(deploy.render(u.read_text(), layout))
        out.append(p)
    return out


def test_rendered_units_run_this_checkouts_vnav(tmp_path):
    for p in _render_all(tmp_path):
        if p.suffix == ".service":
            exe = parse(p)["Service"]["ExecStart"].split()[0]
            assert os.access(exe, os.X_OK), exe


def test_systemd_analyze_verify_every_unit(tmp_path):
    exe = shutil.which("systemd-analyze")
    if not exe:
        pytest.skip("systemd-analyze is not installed (CI installs it: apt-get install -y systemd)")
    files = _render_all(tmp_path)
    env = {**os.environ, "SYSTEMD_UNIT_PATH": f"{tmp_path}:", "SYSTEMD_LOG_LEVEL": "notice"}
    r = subprocess.run([exe, "verify", *map(str, files)], capture_output=True, text=True, env=env, timeout=120)
    # verify warns about hosts without a vnav user only at run time; any message here is a unit problem
    problems = [line for line in (r.stdout + r.stderr).splitlines() if line.strip()]
    assert r.returncode == 0 and not problems, "\n".join(problems)


def test_verify_catches_a_broken_unit(tmp_path):
    """The check above can fail: a typo in a directive is reported."""
    exe = shutil.which("systemd-analyze")
    if not exe:
        pytest.skip("systemd-analyze is not installed (CI installs it: apt-get install -y systemd)")
    bad = tmp_path / "vnav-bad.service"
    good = _render_all(tmp_path)[0]
    bad.write_text(good.read_text().replace("Type=notify", "Type=notfy"))
    r = subprocess.run(
        [exe, "verify", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "SYSTEMD_UNIT_PATH": f"{tmp_path}:"},
    )
    assert "notfy" in (r.stdout + r.stderr)


def test_every_service_scores_ok_in_systemd_analyze_security(tmp_path):
    """systemd's own hardening score (0 safest, 10 worst): every unit at most 2.5 ("OK")."""
    exe = shutil.which("systemd-analyze")
    if not exe:
        pytest.skip("systemd-analyze is not installed (CI installs it: apt-get install -y systemd)")
    scores = {}
    for p in _render_all(tmp_path):
        if p.suffix != ".service":
            continue
        r = subprocess.run(
            [exe, "security", "--offline=yes", "--threshold=25", str(p)],
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, "SYSTEMD_UNIT_PATH": f"{tmp_path}:"},
        )
        last = (r.stdout.strip().splitlines() or ["?"])[-1]
        scores[p.name] = last
        if "unrecognized option" in r.stderr or "Unknown command" in r.stderr:
            pytest.skip(f"this systemd-analyze has no offline security check: {r.stderr.strip()}")
        assert r.returncode == 0, f"{p.name}: {last}"
    assert len(scores) == len(SERVICES)


def test_unit_environment_is_what_the_unit_sets():
    env = deploy.unit_environment("router")
    assert env["PYTHONUNBUFFERED"] == "1"
    assert "worker_threads" in env["ZENOH_RUNTIME"]
    assert deploy.unit_environment("vp") == {"PYTHONUNBUFFERED": "1", "NUMBA_CACHE_DIR": "/var/cache/vnav/numba"}


# Profile options naming a file a process keeps across restarts: under systemd it must be inside a folder the
# unit may write that outlives the process (its StateDirectory, or ReadWritePaths), never /tmp, which
# PrivateTmp gives each run of the unit afresh.
KEPT_FILES = {"state_file", "estop_file", "out"}


@pytest.mark.parametrize("profile", sorted((deploy.DEPLOY / "profiles").glob("*.toml")), ids=lambda p: p.name)
def test_files_a_profile_keeps_survive_a_restart_of_their_unit(profile):
    from vnav.common.config import load_profile

    checked = 0
    for name, options in load_profile(profile).processes.items():
        for key, value in options.items():
            if key not in KEPT_FILES or not isinstance(value, str):
                continue
            assert not value.startswith("/tmp/"), f"{profile.name}: {name}.{key} = {value} is lost on a restart"
            s = parse(deploy.DEPLOY / "systemd" / f"vnav-{name}.service")["Service"]
            writable = [f"/var/lib/{d}" for d in s.get("StateDirectory", "").split()]
            writable += s.get("ReadWritePaths", "").split()
            assert any(value == w or value.startswith(w.rstrip("/") + "/") for w in writable), (
                f"{profile.name}: {name}.{key} = {value} is outside what vnav-{name}.service may write ({writable})"
            )
            checked += 1
    if profile.name == "robot.toml":  # the robot keeps its mission, its engaged e-stop and its recordings
        assert checked >= 3
