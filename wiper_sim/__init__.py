"""wiper_sim: a MuJoCo digital twin of the Active Vapor robotic wiper (README.md; the layout in docs/LAYOUT.md).

One process-wide setting is made here, before numpy and SciPy load their BLAS: one BLAS thread
(OPENBLAS_NUM_THREADS=1, unless the user set it). A trial's linear algebra is small matrices and vectors of a few
thousand entries, called from several threads at once (the scan's perception beside the camera's and the
renderer's); OpenBLAS's own threads only wait and spin on such work. The estimator's fit of the default trial took
2.72-2.83 s with one BLAS thread against 2.93-4.18 s with two on this project's 2-core machine, the same numbers to
the last digit (docs/speed.md). A process that imported numpy before wiper_sim keeps the BLAS threads it started
with.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
