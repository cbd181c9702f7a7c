"""The simulated world: its motion's damped modes and its fault list."""
from __future__ import annotations

import numpy as np

from drivers.sim.motion import DampedMode
from drivers.sim.world import Fault, World


def test_a_free_decay_that_has_died_out_stops_counting():
    kicked = DampedMode(2.0, 1e-3, damping_ratio=0.02, events=((10.0, 5e-3),))
    calm = DampedMode(2.0, 1e-3, damping_ratio=0.02)
    # the decay is still alive a few s after the kick: the two differ
    t = np.linspace(12.0, 14.0, 201)
    assert np.max(np.abs(kicked.accel_mps2(t) - calm.accel_mps2(t))) > 1e-3
    # e^-60 of its amplitude ~240 s after (sigma = 0.25 1/s): nothing left to add
    late = np.linspace(300.0, 301.0, 101)
    for order in ("height_m", "vel_mps", "accel_mps2"):
        a, b = getattr(kicked, order)(late), getattr(calm, order)(late)
        assert np.array_equal(a, b), order
    # and the whole span evaluated at once equals the pieces (the skip is per chunk)
    span = np.concatenate([t, late])
    np.testing.assert_allclose(kicked.accel_mps2(span), np.concatenate([kicked.accel_mps2(t),
                                                                       kicked.accel_mps2(late)]),
                               rtol=0, atol=1e-18)


def test_faults_named_follows_the_list():
    w = World(seed=1, faults=[Fault("i2c_errors", 1.0, 2.0)])
    assert [f.start_s for f in w.faults_named("i2c_errors")] == [1.0]
    assert w.faults_named("accel_unplug") == ()
    w.add_fault(Fault("accel_unplug", 5.0, 6.0))
    w.add_fault(Fault("i2c_errors", 3.0, 4.0))
    assert [f.start_s for f in w.faults_named("i2c_errors")] == [1.0, 3.0]
    assert [f.start_s for f in w.faults_named("accel_unplug")] == [5.0]
    w.faults = [Fault("accel_unplug", 7.0, 8.0)]  # a new list
    assert w.faults_named("i2c_errors") == ()
    assert [f.start_s for f in w.faults_named("accel_unplug")] == [7.0]
