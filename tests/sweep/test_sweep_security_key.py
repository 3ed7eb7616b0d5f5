"""``sweep.security``: the mission names the TLS security file used with a tls:// --scheduler
when --security is not given (issue 28 item 5)."""

from __future__ import annotations

import pytest
import yaml
from test_sweep_tls import (  # noqa: F401 (the fixtures)
    MISSION,
    SWEEP_ARGS,
    no_connections,
    one_line,
    pki,
)
from typer.testing import CliRunner

from covplan.cli import app
from covplan.cli._cluster import check_cluster
from covplan.errors import InputError
from covplan.mission import load_mission

runner = CliRunner()


def mission_with(folder, security: str | None):
    raw = yaml.safe_load(MISSION)
    if security is not None:
        raw["sweep"] = {"security": security}
    p = folder / "m.yaml"
    p.write_text(yaml.safe_dump(raw, sort_keys=False))
    return p


def test_the_missions_security_file_is_the_default_of_security(pki, tmp_path):  # noqa: F811
    (tmp_path / "sec").mkdir()
    (tmp_path / "sec" / "client.yaml").write_text(
        f"ca: {pki}/ca.pem\ncert: {pki}/client.pem\nkey: {pki}/client.key\n")
    m = load_mission(mission_with(tmp_path, "sec/client.yaml"))  # relative to the mission
    assert m.sweep.security == tmp_path / "sec" / "client.yaml"
    tls = check_cluster("tls://127.0.0.1:9", None, False, m.sweep.security)
    assert tls is not None and tls.cert == pki / "client.pem"
    # --security wins; without a scheduler the embedded cluster needs (and reads) none
    assert check_cluster("tls://127.0.0.1:9", pki / "rogue.yaml", False,
                         m.sweep.security).cert == pki / "rogue.pem"  # type: ignore[union-attr]
    assert check_cluster(None, None, False, tmp_path / "none.yaml") is None
    with pytest.raises(InputError, match="is plain tcp://; expected its tls:// address"):
        check_cluster("tcp://127.0.0.1:8786", None, False, m.sweep.security)
    assert load_mission(mission_with(tmp_path, None)).sweep.security is None


def test_a_bad_security_file_named_by_the_mission_is_one_line(pki, tmp_path,  # noqa: F811
                                                              no_connections):  # noqa: F811
    (tmp_path / "sec.yaml").write_text(f"ca: {pki}/ca.pem\ncert: {pki}/client.pem\n")
    mission = mission_with(tmp_path, "sec.yaml")
    line = one_line(runner.invoke(app, ["sweep", str(mission), "-o", str(tmp_path / "s"),
                                        *SWEEP_ARGS, "--scheduler", "tls://127.0.0.1:9"]))
    assert "sec.yaml: key: missing required key" in line, line
    assert no_connections == [] and not (tmp_path / "s").exists()
    for bad, says in ((3, "sweep.security: expected a file path, got a number"),
                      ("", "sweep.security: expected a file path")):
        raw = yaml.safe_load(mission.read_text())
        raw["sweep"]["security"] = bad
        mission.write_text(yaml.safe_dump(raw))
        line = one_line(runner.invoke(app, ["sweep", str(mission), "-o", str(tmp_path / "s"),
                                            *SWEEP_ARGS]))
        assert says in line, line
    raw["sweep"] = {"securty": "x"}
    mission.write_text(yaml.safe_dump(raw))
    line = one_line(runner.invoke(app, ["sweep", str(mission), "-o", str(tmp_path / "s"),
                                        *SWEEP_ARGS]))
    assert "sweep.securty: unknown key" in line and "security" in line, line
