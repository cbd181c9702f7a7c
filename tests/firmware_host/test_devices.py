"""Device health as /health reports it: a fault shorter than the reporting
period is still reported once, then the state as it is."""
from __future__ import annotations

from firmware_host.devices import DEGRADED, FAILED, OK, Health


def test_a_fault_between_two_reports_is_reported_once():
    h = Health()
    h.set(OK, "", 1)  # opened: the initial "not opened yet" is no fault
    assert h.report() == (OK, "")
    h.set(DEGRADED, "read failed: EIO", 2)
    h.set(OK, "", 3)
    assert h.report() == (DEGRADED, "read failed: EIO (then recovered)")
    assert h.report() == (OK, "")


def test_the_worst_of_several_faults_is_the_one_reported():
    h = Health(OK, "")
    h.set(DEGRADED, "FIFO overrun", 1)
    h.set(FAILED, "read failed", 2)
    h.set(DEGRADED, "FIFO overrun", 3)
    h.set(OK, "", 4)
    assert h.report() == (FAILED, "read failed (then recovered)")


def test_a_fault_that_lasts_is_reported_as_it_is():
    h = Health(OK, "")
    h.set(DEGRADED, "read failed", 1)
    assert h.report() == (DEGRADED, "read failed")
    h.set(FAILED, "read failed for 2 s", 2)
    assert h.report() == (FAILED, "read failed for 2 s")
    h.set(DEGRADED, "recovering", 3)  # better, but not well: the failure since the last report
    assert h.report() == (FAILED, "read failed for 2 s (then recovered)")
    assert h.report() == (DEGRADED, "recovering")
