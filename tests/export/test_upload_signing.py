"""`covplan upload` signs like `covplan fly`: with fly.signing_key every message to the vehicle
is signed and a vehicle that does not sign is refused before anything is sent."""

from __future__ import annotations

import pytest
import yaml
from test_upload import exported, fleet, runner

from covplan.cli import app
from covplan.io import mavitems as mi

KEY = bytes(range(32))


@pytest.mark.parametrize("smoothed", ["frost_lab"], indirect=True)
def test_upload_signs_and_refuses_a_vehicle_that_does_not(smoothed, tmp_path):
    names, ports, m = exported(smoothed, tmp_path, "px4")
    raw = yaml.safe_load(m.read_text())
    raw["fly"]["signing_key"] = "fleet.key"  # relative to the mission file
    m.write_text(yaml.safe_dump(raw, sort_keys=False))
    (tmp_path / "fleet.key").write_bytes(KEY)
    args = ["upload", str(tmp_path / "export"), "-m", str(m)]
    env = {"COLUMNS": "200", "XDG_STATE_HOME": str(tmp_path / "state")}
    with fleet(m, names, ports, "px4") as f:  # the fleet does not sign
        r = runner.invoke(app, args, env=env)
        assert r.exit_code != 0, r.output
        assert "no signed heartbeat" in r.output and "SETUP_SIGNING" in r.output, r.output
        assert all(not v.mission.items[mi.MISSION_TYPE_MISSION] for v in f.vehicles.values())
    with fleet(m, names, ports, "px4") as f:
        for v in f.vehicles.values():
            v.enable_signing(KEY)  # keyed: it drops whatever is not signed with KEY
        r = runner.invoke(app, args, env=env)
        assert r.exit_code == 0, r.output
        assert r.output.count("identical") == len(names)
        for v in f.vehicles.values():
            assert v.mission.items[mi.MISSION_TYPE_MISSION] and v.signing_refused == 0
    assert KEY.hex() not in r.output
