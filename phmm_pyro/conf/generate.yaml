# phmm-generate model_path=PATH query="go behind the box left fast" env.NAME=VALUE ...
#   [out=traj.csv] [plot=traj.png]
defaults:
  - override hydra/job_logging: console
  - _self_

model_path: ???
query: ???
env: {}                 # env.NAME=VALUE for every feature the model was trained with
out: null
plot: null
hydra:
  job:
    name: generate
    chdir: false
  run:
    dir: .
  output_subdir: null
