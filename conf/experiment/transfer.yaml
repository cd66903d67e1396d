# @package _global_
# The transfer ablation: parametrisation x dependency x sharing x seeds with the paper's
# holdout (72 runs). Collect with
#   python benchmarks/compare.py multirun/transfer out=transfer
# For the few-demo protocol: experiment=transfer +data=... is not needed, run
#   python scripts/train.py -m experiment=new_primitive dependency=none,linear,gmm,gmm_groups \
#     parametrisation=state,relative,effects seed=0,1,2
defaults:
  - override /data: navigation
holdout: ["go behind the box left"]
protocol: paper
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/transfer
    subdir: ${hydra.job.num}
  sweeper:
    params:
      parametrisation: state,relative,effects
      dependency: none,linear,gmm,gmm_groups
      sharing: shared,per_primitive
      seed: 0,1,2
