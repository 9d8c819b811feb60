"""`python -m navrl` runs the CLI."""

from navrl.cli import app

app()
