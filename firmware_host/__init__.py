"""The appliance: configuration, wiring and supervision, recorder, Modbus
server and the ``midspan`` command line."""

import os as _os

# The appliance's linear algebra is on tiny arrays (3-vectors, a few hundred
# rows), where OpenBLAS's worker threads only spin: on this 2-core machine
# they burnt ~4 ms of CPU per data-second (20 %) and compete with the
# acquisition thread for the cores. One thread, unless the caller says
# otherwise; this must run before numpy is first imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
