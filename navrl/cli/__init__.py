"""The `navrl` command line: thin typer commands that parse, call one function and print.

``app`` (the typer app, errors, signals, shared options) is in :mod:`navrl.cli.app`; each
command group in its own module, imported here in the order `navrl --help` lists them;
every rich table in :mod:`navrl.cli.views`.
"""

import importlib

from navrl.cli.app import app

# Importing a group's module registers its commands; typer lists them in registration order.
for _group in ("worlds", "db", "runs", "training", "evaluation", "compare", "sweep", "export", "render"):
    importlib.import_module(f"navrl.cli.{_group}")


__all__ = ["app"]
