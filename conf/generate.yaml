# python scripts/generate.py model_path=PATH query="go behind the box left fast"
#   env.box_size=2 [out=traj.csv] [plot=traj.png]   (other features: +env.NAME=VALUE)
model_path: ???
query: ???
env:
  box_size: null
out: null
plot: null
hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
