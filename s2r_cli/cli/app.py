"""The ``s2r`` program. Every :class:`~s2r_cli.errors.S2RError` becomes one red line on stderr
and exit code 1 here, in :class:`S2RGroup`, and nowhere else."""

from __future__ import annotations

import inspect
import signal
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import typer
from rich.markup import escape
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

from s2r_cli import __version__
from s2r_cli.cli.common import err_console
from s2r_cli.errors import S2RError

if TYPE_CHECKING:  # typer runs on its vendored copy of click
    from typer._click import Context, Parameter

#: The longest example line of a help text, indent included: at 80 columns, rich's panel
#: padding leaves 78, and a wrapped command line would not be one to copy.
EXAMPLE_WIDTH = 76


def help_text(docstring: str | None) -> str:
    """A command's ``--help`` text from its docstring, for typer's rich mode (which keeps every
    line break within a paragraph and re-wraps each line to the terminal on its own).

    Prose lines are joined into one line per paragraph (rich wraps it to any width); indented
    lines (the ``Examples``) stay verbatim, one per line, and an example longer than
    :data:`EXAMPLE_WIDTH` is continued with `` \\`` before an option, a trailing ``# comment``
    moved to the line above it."""
    out: list[str] = []
    for paragraph in inspect.cleandoc(docstring or "").split("\n\n"):
        lines: list[str] = []
        for line in paragraph.splitlines():
            if line[:1].isspace():
                lines.extend(_example_lines(line))
            elif lines and not lines[-1][:1].isspace():
                lines[-1] = f"{lines[-1]} {line.strip()}"
            else:
                lines.append(line.strip())
        out.append("\n".join(lines))
    return "\n\n".join(out)


def _example_lines(line: str) -> list[str]:
    """One example command as lines of at most :data:`EXAMPLE_WIDTH` (where its words allow)."""
    indent = line[: len(line) - len(line.lstrip())]
    command, hash_, comment = line.strip().partition("  #")
    if len(line.rstrip()) <= EXAMPLE_WIDTH:
        return [line.rstrip()]
    head = [f"{indent}# {comment.strip()}"] if hash_ else []
    groups: list[str] = []  # an option with its values, or a leading word
    for word in command.split():
        if groups and not word.startswith("-"):
            groups[-1] += f" {word}"
        else:
            groups.append(word)
    lines = [indent + groups[0]]
    for group in groups[1:]:
        if len(lines[-1]) + 1 + len(group) + 2 <= EXAMPLE_WIDTH:
            lines[-1] += f" {group}"
        else:
            lines[-1] += " \\"
            lines.append(f"{indent}    {group}")
    return head + lines


class _Option(TyperOption):
    """An option whose help shows no type: a flag nothing, a valued option its ``metavar``
    (``auto|ADDRESS``) if it declares one."""

    def display_type_rich(self, ctx: Context) -> str | None:
        return None if self.is_flag else self.metavar


class _Argument(TyperArgument):
    """An argument whose help shows its name and help, no type."""

    def display_type_rich(self, ctx: Context) -> str | None:
        return None


def untyped(params: list[Parameter]) -> list[Parameter]:
    """``params`` with help that shows no type metavars (typer's rich help shows ``<bool>``,
    ``<path>``, ``<list[str]>`` for each, which says nothing the help text does not): the one
    place every command and the root take their parameters' help from."""
    for param in params:
        if type(param) is TyperOption:
            param.__class__ = _Option
        elif type(param) is TyperArgument:
            param.__class__ = _Argument
    return params


class S2RCommand(TyperCommand):
    """Every ``s2r`` command: its parameters' help without type metavars (:func:`untyped`)."""

    def get_params(self, ctx: Context) -> list[Parameter]:
        return untyped(super().get_params(ctx))


class S2RGroup(TyperGroup):
    def get_params(self, ctx: Context) -> list[Parameter]:
        return untyped(super().get_params(ctx))

    def invoke(self, ctx: Context) -> Any:
        try:
            return super().invoke(ctx)
        except S2RError as exc:
            line = exc.render(self._flags(ctx))
            err_console.print(
                f"[bold red]error:[/] {escape(line)}", highlight=False, soft_wrap=True
            )
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            err_console.print(
                "[yellow]interrupted[/]: finished work is kept; rerun with --resume to continue"
            )
            raise typer.Exit(130) from None

    def _flags(self, ctx: Context) -> dict[str, str]:
        """Request field -> the flag of the running command that sets it (a command's
        parameters are named as the fields of the request it builds)."""
        name = ctx.invoked_subcommand
        command = self.get_command(ctx, name) if name else None
        flags: dict[str, str] = {}
        for param in command.params if command is not None else ():
            longs = [o for o in param.opts if o.startswith("--")]
            if param.name:
                flags[param.name] = longs[0] if longs else param.name.upper()
        return flags


app = typer.Typer(
    cls=S2RGroup,
    name="s2r",
    help="Sim-to-real toolkit for chunk-based VLA policies on a Franka FR3.\n\n"
    "Pipeline: generate-experts -> calibrate/replay -> export-lerobot -> gap-report; "
    "identify fits the simulator's physics to a real session; evaluate and serve-policy run "
    "trained policies on the same stack, and rank-agreement checks that sim ranks policies "
    "as the lab does.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"s2r {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """s2r command-line interface."""


def _register() -> None:
    """Explicit registration of every command (no import side effects)."""
    from s2r_cli.cli.commands import (
        calibrate,
        evaluate,
        export,
        gap_report,
        generate,
        identify,
        rank_agreement,
        replay,
        serve,
    )

    commands: dict[str, Callable[..., None]] = {
        "generate-experts": generate.generate_experts,
        "calibrate": calibrate.calibrate,
        "replay": replay.replay,
        "evaluate": evaluate.evaluate,
        "serve-policy": serve.serve_policy,
        "export-lerobot": export.export_lerobot,
        "gap-report": gap_report.gap_report,
        "identify": identify.identify,
        "rank-agreement": rank_agreement.rank_agreement,
    }
    for name, command in commands.items():
        app.command(name, cls=S2RCommand, help=help_text(command.__doc__))(command)


def command_names() -> tuple[str, ...]:
    """The registered commands in their order (the pipeline's): the one list that
    ``docs/cli.md``, the root ``--help`` and the tests go by."""
    return tuple(c.name for c in app.registered_commands if c.name)


_register()


def main() -> None:
    # A shell starts background jobs with SIGINT ignored, and Python then installs no
    # KeyboardInterrupt handler: Ctrl-C / SIGINT must still stop motions and close bags cleanly.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    app()
