"""The `ctxlog` application: global options and command registration."""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import re

import typer

from .. import __version__
from .output import STATE

app = typer.Typer(
    name="ctxlog",
    help="Forensics for surgical-robot logs: convert Raven II / ROS / JIGSAWS recordings to MCAP, "
    "segment them into surgical context, learn safety constraints, flag violations, detect failures "
    "in video, and review or audit the results. Times are ns since the Unix epoch, units SI.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    add_completion=False,
    rich_markup_mode="markdown",  # docstring paragraphs are re-wrapped to the terminal
)

# One module per command (ctxlog/cli/<name>.py), each with register(app); listed in help order.
COMMANDS = ["info", "recover", "convert", "simulate", "learn", "annotate", "inject", "campaign",
            "evaluate", "export", "review", "cut", "audit", "monitor"]


def _version(value: bool) -> None:
    if value:
        typer.echo(f"ctxlog {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    STATE["debug"] = debug
    STATE["quiet"] = quiet


for _name in COMMANDS:
    if importlib.util.find_spec(f"{__package__}.{_name}") is not None:
        importlib.import_module(f"{__package__}.{_name}").register(app)


# Help text is rendered as Markdown, which drops `<trial>`-style placeholders as HTML tags
# ("one <trial>.mcap per trial" would read "one .mcap per trial"): escape them once, here.
_PLACEHOLDER = re.compile(r"<([A-Za-z_][\w.|-]*)>")


def _keep_placeholders(text: str | None) -> str | None:
    """Escape placeholders outside `code spans` (which Markdown shows verbatim)."""
    if not text:
        return text
    parts = re.split(r"(`[^`]*`)", text)
    return "".join(p if i % 2 else _PLACEHOLDER.sub(r"&lt;\1&gt;", p) for i, p in enumerate(parts))


for _cmd in app.registered_commands:
    _fn = _cmd.callback
    if _fn is None:
        continue
    _fn.__doc__ = _keep_placeholders(_fn.__doc__)
    for _p in inspect.signature(_fn).parameters.values():
        if isinstance(_p.default, typer.models.ParameterInfo):
            _p.default.help = _keep_placeholders(_p.default.help)


def main() -> None:
    app()
