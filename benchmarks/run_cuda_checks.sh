#!/usr/bin/env bash
# The device checks, for a machine with a CUDA GPU (one short run): the CUDA tests (the
# tHMM on both E-step backends and every PHMM preset, 3 parametrisations x 4 dependencies x
# 2 sharings, against the CPU), the wrong-device trap and the PHMM's autograd tests, then
# the EM benchmark's rows for both E-step backends on CUDA and on CPU and the PHMM's
# parameters latency (same machine, same run). Writes to ${OUT:-.}.
set -euo pipefail
out="${OUT:-.}"
python -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name())"
python -m pytest tests/test_cuda.py tests/test_device.py tests/test_phmm_autograd.py -q -rs \
    2>&1 | tee "$out/cuda_tests.txt"
python benchmarks/bench_em.py out="$out/em_cuda.csv" device=cuda repeats=2 \
    systems=[phmm-pyro,phmm-pyro-pyro] 2>&1 | tee "$out/em_cuda.txt"
python benchmarks/bench_em.py out="$out/em_cpu.csv" device=cpu repeats=2 \
    systems=[phmm-pyro,phmm-pyro-pyro,hmmlearn] 2>&1 | tee "$out/em_cpu.txt"
python benchmarks/bench_parameters.py out="$out/parameters_cpu.csv" rounds=2 \
    2>&1 | tee "$out/parameters_cpu.txt"
