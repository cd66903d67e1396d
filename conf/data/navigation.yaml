# The embedded navigation scenario (ground truth and the paper's figures).
_target_: phmm_pyro.scenarios.NavigationScenario
seed: ${seed}
n_per_primitive: 25
