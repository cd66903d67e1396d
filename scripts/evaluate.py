"""Thin wrapper: the command lives in phmm_pyro.cli.evaluate (console script phmm-evaluate)."""
from phmm_pyro.cli.evaluate import main

main()
