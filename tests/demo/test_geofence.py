"""The demo gives the planner a fence whose radius-clear interior is inside the gateway's fence."""

import numpy as np

from trustnav.demo.report import VEHICLE_RADIUS_M
from trustnav.demo.run import GEOFENCE_MARGIN_M, geofences


def test_plans_the_planner_may_choose_pass_the_gateway_fence():
    bounds = [[0.0, 0.0, 0.0], [22.0, 4.5, 3.0]]
    gateway, planner = geofences(bounds)
    lo, hi = np.array(planner["geofence_min"]), np.array(planner["geofence_max"])
    # The planner keeps its radius from its fence: the extreme points it may choose.
    extreme_lo, extreme_hi = lo + VEHICLE_RADIUS_M, hi - VEHICLE_RADIUS_M
    assert np.all(extreme_lo >= np.array(gateway["geofence_min"]) - 1e-9)
    assert np.all(extreme_hi <= np.array(gateway["geofence_max"]) + 1e-9)
    # ... and the fence is not tighter than it needs to be along the walls.
    assert np.allclose(extreme_hi[:2], np.array(gateway["geofence_max"])[:2])
    assert np.allclose(np.array(gateway["geofence_min"])[:2], GEOFENCE_MARGIN_M)
