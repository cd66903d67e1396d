#!/usr/bin/env bash
# The device checks of the Pyro zoo, for a machine with a CUDA GPU (one short run):
# the CUDA tests, then the EM benchmark's rows for both E-step backends on CUDA and on CPU
# (same machine, same run). Writes to ${OUT:-.}.
set -euo pipefail
out="${OUT:-.}"
python -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name())"
python -m pytest tests/test_cuda.py -q -rs 2>&1 | tee "$out/cuda_tests.txt"
python benchmarks/bench_em.py out="$out/em_cuda.csv" device=cuda repeats=2 \
    systems=[phmm-pyro,phmm-pyro-pyro] 2>&1 | tee "$out/em_cuda.txt"
python benchmarks/bench_em.py out="$out/em_cpu.csv" device=cpu repeats=2 \
    systems=[phmm-pyro,phmm-pyro-pyro,hmmlearn] 2>&1 | tee "$out/em_cpu.txt"
