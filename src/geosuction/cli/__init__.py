"""The ``geosuction`` command line: a click group whose subcommands load lazily.

Each subcommand lives in its own module and is imported only when it runs, so
``geosuction score`` never imports an optional extra. Exit codes: 0 success (a
grasp for at least one object), 1 ran but found no grasp, 2 bad input or usage
(one line on stderr, no traceback).
"""

from __future__ import annotations

import importlib
import sys

import click

from .. import __version__

__all__ = ["main", "cli"]

#: command name -> "module:attribute" below geosuction.cli
COMMANDS = {
    "score": "score:score",
    "detect": "detect:detect",
    "experiment": "experiment:experiment",
    "export": "export:export",
    "capture": "hardware:capture",
    "pick": "hardware:pick",
    "run": "hardware:run",
    "evaluate": "evaluate:evaluate",
}

HELP = {
    "score": "Score saved frames: one suction grasp per object.",
    "detect": "Detect objects from a text prompt and write a frame with masks.",
    "experiment": "Run the paper's experiments on synthetic scenes.",
    "export": "Export grasps for peer evaluation toolkits.",
    "capture": "Capture frames or a recording from a RealSense camera.",
    "pick": "Execute a suction pick on a UR robot (or print the plan).",
    "run": "Closed loop: capture, detect, score, pick.",
    "evaluate": "Judge the picks on real frames with an independent seal check.",
}


class LazyGroup(click.Group):
    """A group that imports a subcommand's module only when it is invoked."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        target = COMMANDS.get(name)
        if target is None:
            return None
        module_name, attr = target.split(":")
        try:
            module = importlib.import_module(f"{__name__}.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith(f"{__name__}.{module_name}"):
                return _unavailable(name, "not implemented in this version")
            raise
        return getattr(module, attr)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, HELP.get(name, "")) for name in self.list_commands(ctx)]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


def _unavailable(name: str, why: str) -> click.Command:
    @click.command(name=name, help=f"({why})")
    def command() -> None:
        click.echo(f"geosuction {name}: {why}", err=True)
        sys.exit(2)

    return command


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="geosuction")
def cli() -> None:
    """Training-free suction grasp detection on RGB-D frames."""


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="geosuction")
