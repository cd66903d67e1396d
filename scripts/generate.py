"""Thin wrapper: the command lives in phmm_pyro.cli.generate (console script phmm-generate)."""
from phmm_pyro.cli.generate import main

main()
