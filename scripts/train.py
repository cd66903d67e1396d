"""Thin wrapper: the command lives in phmm_pyro.cli.train (console script phmm-train)."""
from phmm_pyro.cli.train import main

main()
