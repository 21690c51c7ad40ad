"""One BLAS thread per motorbench process: imported first by the command line (cli.py) and by every forkserver
worker (pool_start.PRELOAD), before numpy loads.

Process-level parallelism already uses every core; numpy's OpenBLAS would otherwise start one spinning thread per
core in every process, and two workers on two cores then slow each other down (measured in docs/performance.md:
1.23x speed-up from 1 to 2 workers as shipped, 1.93x with one BLAS thread). The parent process only builds and
validates controllers (products and factorisations of matrices of the horizon's size, 100 x 100), which a second
thread does not speed up but a busy machine slows down several-fold (Case III validation: 0.1 s with one thread,
0.5-0.65 s with two on a loaded 2-core machine). A value the user set is kept.
"""

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")
