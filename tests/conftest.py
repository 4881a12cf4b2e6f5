import os
import sys
from pathlib import Path

# One BLAS thread per process: the machine has two cores and the tests start workers.
for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(variable, "1")

# The shared test plants live beside the tests.
sys.path.insert(0, str(Path(__file__).parent))
