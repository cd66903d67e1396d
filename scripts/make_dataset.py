"""Thin wrapper: the command lives in phmm_pyro.cli.make_dataset (console script phmm-make-dataset)."""
from phmm_pyro.cli.make_dataset import main

main()
