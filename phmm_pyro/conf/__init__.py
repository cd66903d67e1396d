"""The Hydra configs of the command-line tools, shipped inside the package.

``phmm_pyro.conf`` is a package only so that its YAML files install with it; load them with
:func:`phmm_pyro.cli.config_dir` or ``hydra.initialize_config_module("phmm_pyro.conf")``.
"""
