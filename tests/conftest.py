"""The suite computes as the appliance does: one BLAS thread. ``firmware_host`` sets it (its
one home) before numpy loads; without this, a worker whose first test module imported numpy
first ran OpenBLAS's threads, and a result that hangs on the order of float sums (an OMA fit)
differed from worker to worker and from the product."""
import firmware_host  # noqa: F401  (first: it sets the BLAS thread count before numpy loads)
