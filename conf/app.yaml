# phmm-app [model_path=PATH] [host=127.0.0.1] [port=8765] [open_browser=false]
#   [generation policy keys, as phmm-generate's]
defaults:
  - override hydra/job_logging: console
  - _self_

model_path: null        # a model file; null: the embedded navigation model, trained once
                        # into $XDG_CACHE_HOME/phmm-pyro (~/.cache/phmm-pyro) on first start
host: 127.0.0.1         # only this machine; give host=0.0.0.0 to serve a tablet on the LAN
port: 8765              # 0: any free port (the address is printed)
open_browser: false     # true: open the page in the default browser
device: cpu             # where the model's tensors go (cpu | cuda | cuda:1 ...)
# phmm-train overrides for the default model, e.g. default_train="['n_states=6']" (a changed
# list trains a new cached model)
default_train: []
# What generate refuses, bounds and flags (as phmm-generate; README, "What generate refuses"):
extrapolation_limit: 1.0
min_probability: 0.6
duration_factor: 3.0
peak_speed_factor: 2.0
obstacle_margin: 0.1
strict: false
hydra:
  job:
    name: app
    chdir: false
  run:
    dir: .
  output_subdir: null
