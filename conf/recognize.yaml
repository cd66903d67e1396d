# phmm-recognize model_path=PATH trajectory=FILE.csv env.NAME=VALUE ...
#   [sentence="go behind the box left"] out=recognized.csv [plot=recognized.png]
defaults:
  - override hydra/job_logging: console
  - _self_

model_path: null        # required
device: cpu             # where the model's tensors go (cpu | cuda | cuda:1 ...)
trajectory: null        # required: a CSV of one trajectory (t, x, y)
demo_id: null           # which demonstration, when the file holds several
sentence: null          # the spoken command, if any: enables the disagreement flag
env: {}                 # env.NAME=VALUE for every feature the model was trained with
out: null              # required: the CSV written (one row per sample)
plot: null              # .png, .pdf or .svg
strict: false           # true: refuse a novel motion (exit 2) instead of a warning
# disagreement: the named primitive's tempered posterior (one independent observation per
# correlation_time seconds) below threshold for hold seconds; the position evidence
# weighted by position_weight in it (by recognizer.position_weight in the posterior)
rule:
  threshold: 0.005
  hold: 0.1
  correlation_time: 0.4
  position_weight: 0.1
# OnlineRecognizer options (e.g. recognizer.position=false: the tHMMs' features alone)
recognizer:
  position: true
  position_weight: 1.0
hydra:
  job:
    name: recognize
    chdir: false
  run:
    dir: .
  output_subdir: null
