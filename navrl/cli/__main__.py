"""`python -m navrl.cli` runs the CLI."""

from navrl.cli import app

app()
