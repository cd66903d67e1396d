# phmm-describe model_path=PATH trajectory=FILE.csv [env.NAME=VALUE ...]
# Environment features left out are estimated by maximum likelihood.
defaults:
  - override hydra/job_logging: console
  - _self_

model_path: ???
trajectory: ???
env: {}                 # env.NAME=VALUE for each known feature (names from the model)
hydra:
  job:
    name: describe
    chdir: false
  run:
    dir: .
  output_subdir: null
