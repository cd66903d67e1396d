# python scripts/describe.py model_path=PATH trajectory=FILE.csv [env.box_size=2]
model_path: ???
trajectory: ???
env:
  box_size: null
hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
