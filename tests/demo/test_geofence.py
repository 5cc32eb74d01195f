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


def test_the_demo_gateway_refuses_plans_beside_a_mapped_obstacle(tmp_path, monkeypatch):
    import json

    from trustnav.demo.run import OCCUPANCY_CLEARANCE_M, DemoConfig, _services
    from trustnav_gateway.service import GatewaySettings

    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"bounds": [[0.0, 0.0, 0.0], [22.0, 4.5, 3.0]]}))
    entries = _services(DemoConfig(), tmp_path, scene, [(1.0, 2.0, 0.0)], (20.0, 2.0, 1.2))
    gateway = next(e for e in entries if e.name.startswith("vehicle_gateway"))
    monkeypatch.setenv("TRUSTNAV_GATEWAY_SUPERVISOR", gateway.env["TRUSTNAV_GATEWAY_SUPERVISOR"])
    supervisor = GatewaySettings().supervisor
    assert supervisor.occupancy_clearance_m == OCCUPANCY_CLEARANCE_M == 0.1
    assert tuple(supervisor.geofence_max) == (
        22.0 - GEOFENCE_MARGIN_M,
        4.5 - GEOFENCE_MARGIN_M,
        2.7,
    )
