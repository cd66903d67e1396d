"""Thin wrapper: the command lives in phmm_pyro.cli.app (console script phmm-app)."""
from phmm_pyro.cli.app import main

main()
