# phmm-generate model_path=PATH query="go behind the box left fast" env.NAME=VALUE ...
#   [out=traj.csv] [plot=traj.png]
defaults:
  - override hydra/job_logging: console
  - _self_

model_path: null        # required
device: cpu             # where the model's tensors go (cpu | cuda | cuda:1 ...)
query: null             # the sentence (required)
env: {}                 # env.NAME=VALUE for every feature the model was trained with
out: null
plot: null               # .png, .pdf or .svg
# What generate refuses, bounds and flags (README, "What generate refuses"):
extrapolation_limit: 1.0 # clamp env features beyond the training range +- this x the range
min_probability: 0.6     # a best primitive below this is ambiguous
duration_factor: 3.0     # duration and path length within this factor of the demos'
peak_speed_factor: 2.0   # peak speed at most this x the fastest demo's
obstacle_margin: 0.1     # obstacles inflated by this x their half-size
strict: false            # true: refuse (exit 2) instead of a warning
hydra:
  job:
    name: generate
    chdir: false
  run:
    dir: .
  output_subdir: null
