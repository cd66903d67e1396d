# python scripts/evaluate.py model_path=PATH [out=metrics.csv]
model_path: ???
out: metrics.csv
hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
