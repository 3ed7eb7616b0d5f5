"""The operator's view: logs off a terminal, the 80 x 24 live table, one vocabulary across
commands, help that is true, one-line usage errors."""

from __future__ import annotations

import math
import re
from types import SimpleNamespace

import pytest
import typer
from cp_helpers import ROOT, help_examples
from rich.console import Console
from typer.testing import CliRunner

from covplan.cli import _app as cli_app
from covplan.cli import app
from covplan.cli._usage import OUTPUTS, hoist_log, nearest
from covplan.cli.fly import LEGEND, LiveTable

runner = CliRunner()
MISSION = str(ROOT / "missions/paper_sim.yaml")


def _commands():
    group = typer.main.get_command(app)
    return group, {n: c for n, c in group.commands.items() if not c.hidden}


# -- logs off a terminal -------------------------------------------------------------------

@pytest.fixture
def fast_lines(monkeypatch):
    monkeypatch.setattr(cli_app.StageLines, "FIRST_LINE", 0.0)
    monkeypatch.setattr(cli_app.StageLines, "EVERY", 0.02)


def test_plan_off_a_terminal_writes_whole_lines_with_progress(tmp_path, fast_lines):
    r = runner.invoke(app, ["plan", "-m", MISSION, "-o", str(tmp_path / "p"), "--duration",
                            "30"])
    assert r.exit_code == 0, r.output
    text = r.output
    assert text.endswith("\n")
    assert "…" not in text  # nothing cut to 80 columns
    assert any(len(line) > 80 for line in text.splitlines())  # the summary table is whole
    assert "gradient p/u" in text and "held" in text
    progress = [line for line in text.splitlines() if line.startswith("plan ")]
    assert any(re.search(r"t=\d+\.\d/30 s +Cov -?\d", line) for line in progress), progress
    assert re.search(r"total Cov -?\d", text)


def test_log_file_has_the_same_lines_with_times(tmp_path, fast_lines):
    log = tmp_path / "plan.log"
    # 30 s of simulated time, as above: a 5 s plan on warm kernels can end before a line
    r = runner.invoke(app, ["plan", "-m", MISSION, "-o", str(tmp_path / "p"), "--duration", "30",
                            "--log", str(log)])
    assert r.exit_code == 0, r.output
    lines = log.read_text().splitlines()
    assert lines and all(re.match(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ ", line) for line in lines)
    assert any("total Cov" in line for line in lines)
    assert any(re.search(r"plan .*Cov", line) for line in lines), lines
    assert log.read_text().endswith("\n")
    cli_app.LOG.file.close()
    cli_app.LOG.file = cli_app.LOG.console = None


def test_log_moves_in_front_of_the_command():
    assert hoist_log(["plan", "-m", "m.yaml", "--log", "x.log"]) == \
        ["--log", "x.log", "plan", "-m", "m.yaml"]
    assert hoist_log(["fly", "--log=x.log", "t"]) == ["--log=x.log", "fly", "t"]
    assert hoist_log(["fly", "--", "--log", "x"]) == ["fly", "--", "--log", "x"]


# -- the live table ------------------------------------------------------------------------

def _run(k: int, phase: str = "track", mode: str = "OFFBOARD"):
    link = SimpleNamespace(autopilot="px4", mode=mode, armed=True, battery=87.0,
                           heartbeat_age=lambda: 0.3)
    return SimpleNamespace(name=f"uav{k}", link=link, phase=phase, waiting_for="", left=False,
                           reason="", role="member", error=0.042 * k, start_distance=math.nan,
                           warnings=[], last_text=lambda with_age=False: ("[0.2 s] " if with_age
                                                                   else "") + "Takeoff detected "
                           "and a long message that has to be cut")


def _render(table, width=80, height=24) -> list[str]:
    c = Console(width=width, height=height, record=True, color_system=None)
    with c.capture() as cap:
        c.print(table)
    return cap.get().splitlines()


def test_live_table_fits_80_by_24_for_8_vehicles():
    lines = _render(LiveTable().table([_run(k) for k in range(1, 9)], 24))
    assert len(lines) <= 24, "\n".join(lines)
    assert max(len(line) for line in lines) <= 80, "\n".join(lines)
    text = "\n".join(lines)
    for k in range(1, 9):
        row = rf"uav{k} +PX4 +OFFBOARD +y +track +{0.042 * k:.2f} +87 +0.3 \[0.2 s\] Tak"
        assert re.search(row, text), text
    assert text.count(LEGEND.split(";")[0]) == 1  # the abbreviations, once


def test_live_table_sums_up_what_does_not_fit():
    runs = [_run(k, "transit" if k % 2 else "track") for k in range(1, 31)]
    lines = _render(LiveTable().table(runs, 24))
    assert len(lines) <= 24 and max(len(line) for line in lines) <= 80
    text = "\n".join(lines)
    summary = [line for line in lines if line.lstrip().startswith("+")]
    assert len(summary) == 1, text
    hidden = int(summary[0].split()[0][1:])
    shown = sum(1 for line in lines if re.match(r"uav\d+ ", line))
    assert shown + hidden == 30


def test_fly_off_a_terminal_says_phase_changes_and_errors(monkeypatch):
    said: list[str] = []
    monkeypatch.setattr("covplan.cli.fly.say", said.append)
    monkeypatch.setattr("covplan.cli.fly.plain_lines", lambda: True)
    live = LiveTable()
    live.EVERY = live.next_line = 0.0
    runs = [_run(1, "takeoff"), _run(2, "takeoff")]
    live.update(runs)
    runs[0].phase = "track"
    live.update(runs)
    assert 'fly uav1: takeoff (mode OFFBOARD, armed); autopilot says "Takeoff detected and ' \
        'a long message that has to be cut"' in said
    assert any(line.startswith("fly uav1: track") for line in said)
    assert sum(line.startswith("fly uav2:") for line in said) == 1  # no change, no line
    assert any(re.match(r"fly \[\d+ s\] uav1 track 0\.04 m?", line) or
               re.match(r"fly \[\d+ s\] uav1 track error 0\.04 m", line) for line in said), said


# -- one vocabulary ------------------------------------------------------------------------

def _options(command):
    return {o: p for p in command.params if getattr(p, "opts", None) and not p.hidden
            and p.param_type_name == "option" for o in p.opts if o.startswith("--")}


#: options that share a name but not a concept: what each command writes, a speed bound
#: (smooth) against a leg speed (export), a fleet size (sim) against sizes to try (sweep),
#: the figure format (report) against the export formats
DIFFERENT = {"--output", "--speed", "--agents", "--format"}


def test_shared_options_are_spelled_and_documented_alike():
    """An option in several commands has one placeholder and help that opens alike."""
    _, commands = _commands()
    seen: dict[str, list[tuple[str, object]]] = {}
    for name, command in commands.items():
        for opt, p in _options(command).items():
            seen.setdefault(opt, []).append((name, p))
    shared = {opt: uses for opt, uses in seen.items() if len(uses) > 1}
    assert {"--mission", "--seed", "--duration", "--landmarks", "--force"} <= set(shared)
    for opt, uses in shared.items():
        if opt in DIFFERENT:
            continue
        assert len({p.metavar for _, p in uses}) == 1, (opt, [(n, p.metavar) for n, p in uses])
        opening = {" ".join((p.help or "").split()[:1]) for _, p in uses}
        assert len(opening) == 1, (opt, [(n, p.help) for n, p in uses])
    for name, command in commands.items():
        opts = _options(command)
        if "--mission" in opts:
            assert "-m" in opts["--mission"].opts, name
        if "--output" in opts:
            assert opts["--output"].metavar == OUTPUTS[name]
    for name in ("plan", "run", "sweep", "fly", "smooth", "export", "upload", "report", "sim"):
        assert "--mission" in _options(commands[name]), name
    for name in ("plan", "run"):
        assert {"--seed", "--duration", "--landmarks", "--strict"} <= set(_options(commands[name]))
    assert "--vehicles" not in _options(commands["sim"]) and "--agents" in _options(commands["sim"])
    assert {"--seed-count", "--standoff"} <= set(_options(commands["sweep"]))


def test_help_has_real_placeholders_and_one_form_of_default():
    group, commands = _commands()
    for name in [None, *commands]:
        args = ["--help"] if name is None else [name, "--help"]
        r = runner.invoke(app, args, env={"COLUMNS": "200"})
        assert r.exit_code == 0, r.output
        text = r.output
        assert "<bool>" not in text and not re.search(r"<(int|float|path|str|text)", text), name
        assert not re.search(r"\{[a-z_]+\}", text), name
        assert "[default:" not in text, name
        assert not re.search(r" \.\s*(│|$)", text, re.M), name
        assert not re.search(r"\[(\d|auto|px4|export\.)[^\]]*\]\.?\s*│", text), name
    fly = typer.main.get_command(app).commands["fly"]
    assert "required" in next(p.help for p in fly.params if p.name == "output")


def test_old_spellings_still_work_with_a_note(tmp_path):
    r = runner.invoke(app, ["sweep", "-m", MISSION, "-o", str(tmp_path / "s"), "--D", "0"])
    assert r.exit_code == 2 and "--D is deprecated; use --standoff" in r.output, r.output


def test_the_mission_once_as_argument_or_option(tmp_path):
    r = runner.invoke(app, ["plan", "-o", str(tmp_path / "p")])
    assert r.exit_code == 2 and r.output.startswith("error: give a mission: -m MISSION")
    r = runner.invoke(app, ["plan", MISSION, "-m", str(tmp_path / "other.yaml")])
    assert r.exit_code == 2 and "give the mission once" in r.output


# -- usage errors --------------------------------------------------------------------------

@pytest.mark.parametrize("args, want", [
    (["plna"], "did you mean plan?"),
    (["swep"], "did you mean sweep?"),
    (["plan", MISSION, "--sed", "3"], "did you mean --seed?"),
    (["fly", "t", "--dryrun"], "did you mean --dry-run?"),
    (["sim", "--vehicle", "2"], "no such option --vehicle"),
    (["plan", MISSION, "--starts", "0"], "--starts"),
    (["export", "t"], "Missing option"),
])
def test_usage_errors_are_one_line_naming_the_nearest(args, want):
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    lines = r.output.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    assert want in lines[0], r.output
    assert "upload" not in lines[0] or args[0] == "upload"
    assert "╭" not in r.output and "Usage:" not in r.output


def test_nearest_is_one_name_or_none():
    assert nearest("plna", ["plan", "upload", "sweep"]) == "plan"
    assert nearest("xyzzy", ["plan", "upload"]) is None
    assert nearest("--star", ["--starts", "--strict"]) == "--starts"


# -- the examples in the help run as written -----------------------------------------------

def test_every_command_has_an_example_that_parses():
    group, commands = _commands()
    examples = help_examples()
    assert set(examples) >= {"extract", "plan", "smooth", "fly", "run", "report", "sweep",
                             "export", "upload", "sim", "schema"}
    for name, args in examples.items():
        command = group.commands[name]
        ctx = command.make_context(name, list(args), parent=group.make_context("covplan", [name]))
        for p in command.params:  # every file the example names is bundled
            v = ctx.params.get(p.name)
            if isinstance(v, __import__("pathlib").Path) and str(v).startswith(("missions/",
                                                                               "examples/")):
                assert (ROOT / v).is_file(), (name, v)
