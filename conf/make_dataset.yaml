# python scripts/make_dataset.py out=demos.csv seed=0 [plot=fig5.png] [n_per_primitive=25]
out: demos.csv
seed: 0
n_per_primitive: 25
plot: null

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
