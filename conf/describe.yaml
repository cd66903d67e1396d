# phmm-describe model_path=PATH trajectory=FILE.csv [env.NAME=VALUE ...] [uncertainty=true]
# Environment features left out are estimated by maximum likelihood.
defaults:
  - override hydra/job_logging: console
  - _self_

model_path: null        # required
device: cpu             # where the model's tensors go (cpu | cuda | cuda:1 ...)
trajectory: null        # required: a CSV of one trajectory (t, x, y)
demo_id: null           # which demonstration, when the file holds several
env: {}                 # env.NAME=VALUE for each known feature (names from the model)
uncertainty: false      # true: the posterior of the unknown features (MAP, mean, 90 % interval)
strict: false           # true: refuse a novel motion (exit 2) instead of a warning
hydra:
  job:
    name: describe
    chdir: false
  run:
    dir: .
  output_subdir: null
