# A 3-D reaching task (z column; environment feature: the obstacle's height).
_target_: phmm_pyro.scenarios.Reach3DScenario
seed: ${seed}
n_per_primitive: 12
