# phmm-make-dataset out=demos.csv seed=0 [plot=fig5.png] [n_per_primitive=25]
defaults:
  - override hydra/job_logging: console
  - _self_

out: demos.csv
seed: 0
n_per_primitive: 25
plot: null

hydra:
  job:
    name: make_dataset
    chdir: false
  run:
    dir: .
  output_subdir: null
