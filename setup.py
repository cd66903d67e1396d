"""Packaging glue pyproject.toml cannot say alone: the top-level ``conf/`` (the Hydra configs,
beside ``phmm_pyro/`` as the design card has it) is shipped inside the package as
``phmm_pyro/conf``, so an installed ``phmm-train`` finds it from any directory."""

from setuptools import find_packages, setup

setup(packages=[*find_packages(include=["phmm_pyro", "phmm_pyro.*"]), "phmm_pyro.conf"],
      package_dir={"phmm_pyro.conf": "conf"})
