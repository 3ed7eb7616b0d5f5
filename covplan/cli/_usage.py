"""How covplan's commands present themselves: placeholders and defaults in --help written one
way, and usage errors (an unknown command or option, a missing argument) as one ``error:``
line that names the nearest command or option, exit 2.

:class:`CovplanGroup` is the app's click group (``typer.Typer(cls=...)``): it rewrites every
command's parameters once as typer builds them (:func:`tidy_params`) and turns click's usage
errors into one line (:meth:`CovplanGroup.main`).
"""

from __future__ import annotations

import sys
from typing import Any

import typer
from typer._click import exceptions as cx  # typer's own copy of click (what it raises)
from typer._click.core import Command, Context, Parameter
from typer.core import TyperArgument, TyperGroup, TyperOption
from typer.exceptions import Abort

#: The placeholder of every option that takes a value, by option name; one per concept, so
#: that a shared option reads alike in every command (tests/cli/test_cli_vocabulary.py).
METAVARS: dict[str, str] = {
    "--mission": "MISSION", "--landmarks": "LANDMARKS.ply", "--seed": "SEED",
    "--seed-count": "N", "--duration": "SECONDS", "--record-every": "N", "--starts": "K",
    "--scheduler": "ADDRESS", "--security": "FILE", "--workers": "N",
    "--vehicle": "NAME=CONNECTION", "--spare": "NAME=CONNECTION", "--agents": "N",
    "--base-port": "PORT", "--autopilot": "px4|ardupilot", "--ready-delay": "[NAME=]SECONDS",
    "--spawn": "NAME=LAT,LON,ALT", "--drop-mission-item": "SEQ", "--signing-key": "FILE",
    "--plan": "PLAN_DIR", "--standoff": "D[,D...]", "--target-seen": "SHARE",
    "--voxel": "METRES", "--k": "K", "--z-min": "METRES", "--z-max": "METRES",
    "--max-landmarks": "N", "--units": "auto|m|ft|us-ft", "--tolerance": "METRES",
    "--speed": "M/S", "--accel": "M/S^2", "--yaw-rate": "RAD/S", "--rate": "HZ",
    "--sync": "auto|always|never", "--stagger": "SECONDS", "--log": "FILE",
}

#: ``-o/--output`` of each command: what it writes
OUTPUTS: dict[str, str] = {
    "extract": "LANDMARKS.ply", "plan": "PLAN_DIR", "smooth": "TRAJ_DIR", "fly": "FLIGHT_DIR",
    "run": "OUT", "report": "REPORT_DIR", "sweep": "SWEEP_DIR", "export": "EXPORT_DIR",
    "watch": "FLIGHT_DIR|PLAN_DIR", "agent": "FLIGHT_DIR",
}

#: options whose placeholder depends on the command
PER_COMMAND: dict[tuple[str, str], str] = {
    ("sweep", "--agents"): "SIZES", ("report", "--format"): "png|svg",
    ("export", "--format"): "FORMATS",
}


def _fallback(param: Parameter) -> str:
    try:
        kind = param.bare_type()  # type: ignore[attr-defined]
    except Exception:
        kind = "str"
    kind = kind.removeprefix("list[").removesuffix("]")
    return {"int": "N", "float": "NUMBER", "Path": "PATH"}.get(kind, "TEXT")


def _default_text(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return ",".join(str(v) for v in value)
    return str(value)


def tidy_params(name: str, command: Command) -> None:
    """Real placeholders (MISSION, PLAN_DIR, N; none for a flag), each default written
    ``(default: X)`` at the end of its help line, once."""
    _quiet_help_option(command)
    for p in command.params:
        if isinstance(p, TyperArgument):
            if p.metavar is None:
                p.metavar = (p.name or "arg").upper()
            usage = p.metavar if p.required else f"[{p.metavar}]"
            p._usage_display_name = lambda usage=usage: usage  # type: ignore[method-assign]
            p.display_type_rich = lambda ctx: None  # type: ignore[method-assign]
            continue
        if not isinstance(p, TyperOption):
            continue
        if p.is_flag or p.count:
            p.metavar = ""
        elif p.metavar is None:
            long = next((o for o in p.opts if o.startswith("--")), p.opts[0])
            if long == "--output":
                p.metavar = OUTPUTS.get(name, "PATH")
            else:
                p.metavar = PER_COMMAND.get((name, long)) or METAVARS.get(long) or _fallback(p)
        text = (p.help or "").rstrip()
        shown = p.show_default is not False and p.default is not None and not p.is_flag \
            and not callable(p.default) and "(default" not in text and p.name != "help"
        if shown:
            text = text[:-1] if text.endswith(".") else text
            text = f"{text} (default: {_default_text(p.default)})."
        p.help = text
        p.show_default = False


def _quiet_help_option(command: Command) -> None:
    """-h/--help without a placeholder (click makes it as the help is drawn)."""
    make = command.get_help_option

    def get_help_option(ctx: Context):  # type: ignore[no-untyped-def]
        opt = make(ctx)
        if opt is not None:
            opt.metavar = ""
        return opt

    command.get_help_option = get_help_option  # type: ignore[method-assign]


def _distance(a: str, b: str) -> int:
    """Edit distance with transpositions (``plna`` is one step from ``plan``)."""
    d = {(i, -1): i + 1 for i in range(-1, len(a))}
    d.update({(-1, j): j + 1 for j in range(-1, len(b))})
    for i, ca in enumerate(a):
        for j, cb in enumerate(b):
            d[i, j] = min(d[i - 1, j] + 1, d[i, j - 1] + 1, d[i - 1, j - 1] + (ca != cb))
            if i and j and ca == b[j - 1] and a[i - 1] == cb:
                d[i, j] = min(d[i, j], d[i - 2, j - 2] + 1)
    return d[len(a) - 1, len(b) - 1]


def nearest(word: str, choices: list[str]) -> str | None:
    """The one choice nearest to ``word`` (a prefix of it, else within a third of its
    length in edits), None when nothing is that near."""
    if not word or not choices:
        return None
    starts = sorted(c for c in choices if c.startswith(word) and word.strip("-"))
    if len(starts) == 1:
        return starts[0]
    best = min(sorted(choices), key=lambda c: _distance(word, c))
    limit = max(1, len(word.strip("-")) // 3)
    return best if _distance(word, best) <= limit else None


def _option_names(command: Command) -> list[str]:
    return [o for p in command.params if isinstance(p, TyperOption) and not p.hidden
            for o in (*p.opts, *p.secondary_opts) if o.startswith("--")]


def usage_line(exc: cx.ClickException) -> str:
    """A click usage error as one line: what was wrong, the nearest right thing, where to
    look (``covplan plan -h``)."""
    ctx = getattr(exc, "ctx", None)
    where = ctx.command_path if ctx is not None else "covplan"
    if isinstance(exc, cx.NoSuchOption):
        near = nearest(exc.option_name, _option_names(ctx.command)) if ctx else None
        text = f"{where}: no such option {exc.option_name}"
        text += f"; did you mean {near}?" if near else ""
    else:
        text = f"{where}: {' '.join(exc.format_message().split())}"
        text = text.rstrip(".")
    return f"{text} (see {where} -h)"


def hoist_log(args: list[str]) -> list[str]:
    """``--log FILE`` anywhere before a ``--`` moved in front of the command, where the
    app's own option takes it (so that every command takes it)."""
    out, front, k = [], [], 0
    while k < len(args):
        a = args[k]
        if a == "--":
            out += args[k:]
            break
        if a == "--log" and k + 1 < len(args):
            front += args[k:k + 2]
            k += 2
            continue
        if a.startswith("--log="):
            front.append(a)
        else:
            out.append(a)
        k += 1
    return front + out


class CovplanGroup(TyperGroup):
    """The app's group: tidied --help of every command, one-line usage errors."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        for name, command in self.commands.items():
            tidy_params(name, command)
        tidy_params("covplan", self)

    def resolve_command(self, ctx: Context, args: list[str]):  # type: ignore[no-untyped-def]
        name = args[0] if args else ""
        if args and name not in self.commands and not name.startswith("-"):
            visible = [n for n, c in self.commands.items() if not c.hidden]
            near = nearest(name, visible)
            hint = f"did you mean {near}?" if near else f"the commands: {', '.join(visible)}"
            raise cx.UsageError(f"no such command {name!r}; {hint}", ctx)
        return super().resolve_command(ctx, args)

    def main(self, args: Any = None, prog_name: str | None = None,  # type: ignore[override]
             complete_var: str | None = None, standalone_mode: bool = True,
             **extra: Any) -> Any:
        from covplan.cli._app import err

        args = hoist_log(list(sys.argv[1:] if args is None else args))
        try:
            rv = super().main(args=args, prog_name=prog_name or "covplan",
                              complete_var=complete_var, standalone_mode=False, **extra)
        except cx.NoArgsIsHelpError as exc:  # `covplan` alone: the help
            typer.echo(exc.ctx.get_help())
            rv = 0
        except cx.ClickException as exc:
            from rich.markup import escape

            err.print(f"[bold red]error:[/] {escape(usage_line(exc))}", soft_wrap=True)
            rv = exc.exit_code
        except Abort:
            err.print("[bold red]interrupted[/]")
            rv = 130
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)
