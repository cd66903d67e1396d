# Your own demonstrations: phmm-train data=file data.path=demos.csv
_target_: phmm_pyro.scenarios.FileScenario
path: ???
min_samples: ${n_states}
