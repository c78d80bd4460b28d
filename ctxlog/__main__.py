"""`python -m ctxlog` runs the CLI."""

from ctxlog.cli import main

main()
