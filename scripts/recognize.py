"""Thin wrapper: the command lives in phmm_pyro.cli.recognize (console script phmm-recognize)."""
from phmm_pyro.cli.recognize import main

main()
