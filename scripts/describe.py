"""Thin wrapper: the command lives in phmm_pyro.cli.describe (console script phmm-describe)."""
from phmm_pyro.cli.describe import main

main()
