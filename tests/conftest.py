"""The suite runs torch and the BLAS at one thread, in its own process and in every process it
starts, as `planner train` does (DQNConfig.torch_threads): on CI's 2 shared cores two OpenMP
threads of tiny ops wait on each other (DQfD pre-training on paper-2 was 26x slower at load 5).
An explicit setting in the environment wins."""

import os

for _name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_name, "1")  # before any test module imports torch or numpy
