"""The ``simcore`` command: bake, mesh, validate, info, usd, free, bench, warmup, gallery, wedge.

One subcommand a module of simcore/commands, each with ``HELP`` (its line in ``simcore
--help``), ``add_arguments(parser)`` and ``run(args) -> exit status``. Bad input prints one
``error: ...`` line (naming the file, the key, the allowed values and what was given) and exits
with status 2, having written nothing.
"""

from __future__ import annotations

import argparse
import importlib

from simcore import __version__
from simcore.commands.arguments import UsageError, report_error
from simcore.scene import SceneError

COMMANDS = {  # name -> module, in the order of ``simcore --help``
    "bake": "simcore.commands.bake",
    "mesh": "simcore.commands.mesh",
    "validate": "simcore.commands.validate",
    "info": "simcore.commands.info",
    "usd": "simcore.commands.usd",
    "free": "simcore.commands.free",
    "bench": "simcore.commands.bench.substep",
    "warmup": "simcore.commands.warmup",
    "gallery": "simcore.commands.gallery",
    "wedge": "simcore.commands.wedge",
}


def _parser() -> tuple[argparse.ArgumentParser, dict]:
    parser = argparse.ArgumentParser(prog="simcore", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"simcore {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    modules = {}
    for name, path in COMMANDS.items():
        modules[name] = importlib.import_module(path)  # no command imports Taichi before it runs
        modules[name].add_arguments(sub.add_parser(name, help=modules[name].HELP))
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    parser, modules = _parser()
    args = parser.parse_args(argv)
    try:
        return modules[args.command].run(args)
    except (SceneError, UsageError) as exc:
        report_error(str(exc), getattr(args, "progress", "bar"))
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
