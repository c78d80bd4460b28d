"""`python -m ctxlog` runs the CLI."""

from ctxlog.cli.app import main

main()
