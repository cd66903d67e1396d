# python scripts/recognize.py model_path=PATH trajectory=FILE.csv env.box_size=2
#   [sentence="go behind the box left"] [out=recognized.csv] [plot=recognized.png]
model_path: ???
trajectory: ???
sentence: null
env:
  box_size: null
out: recognized.csv
plot: null
# disagreement: the named primitive's tempered posterior (one independent observation per
# correlation_time seconds) below threshold for hold seconds
rule:
  threshold: 0.005
  hold: 0.1
  correlation_time: 0.4
hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
