# phmm-evaluate model_path=PATH [out=metrics.csv]
defaults:
  - override hydra/job_logging: console
  - _self_

model_path: null        # required
device: cpu             # where the model's tensors go (cpu | cuda | cuda:1 ...)
out: metrics.csv
hydra:
  job:
    name: evaluate
    chdir: false
  run:
    dir: .
  output_subdir: null
