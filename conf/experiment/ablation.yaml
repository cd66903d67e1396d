# @package _global_
# The ablation sweep: phmm-train experiment=ablation [hydra/launcher=joblib]
# 3 dependency models x 2 sharings x 3 state counts x 2 feature sets x 3 seeds = 108 runs,
# with the paper's holdout; each run writes metrics.json. Collect with
#   python benchmarks/compare.py multirun/ablation out=ablation
defaults:
  - override /data: navigation
holdout: ["go behind the box left"]
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/ablation
    subdir: ${hydra.job.num}
  sweeper:
    params:
      dependency: none,linear,gmm
      sharing: shared,per_primitive
      n_states: 4,8,12
      features: curvature,heading
      seed: 0,1,2
