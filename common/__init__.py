"""What the services share: bus, messages, keys, config, clock, devices, simulation.

Importing this package caps the BLAS and OpenMP thread pools at one thread unless the
environment already says otherwise. Every matrix here is small (at most a few hundred
rows and columns), where a second BLAS thread only adds hand-offs, and a station runs
its services side by side on few cores: with OpenBLAS's default of one thread per core,
an MLP fit (``services/state_estimator/mlp.py``) was measured 10–60 × slower on the
loaded 2-core machine. The variables must be set before numpy is first imported, which
is why they live here, in the package every service and test imports first.
"""

import os as _os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_name, "1")
