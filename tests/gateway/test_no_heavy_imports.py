"""The gateway runs on a companion computer: its modules import and work with torch and open3d
made unimportable (a sys.modules sentinel), and its CLI module imports without pymavlink."""

import subprocess
import sys
import textwrap

BLOCKED = ("torch", "open3d", "cv2", "transformers", "matplotlib", "diffusers")


def run_isolated(code: str) -> subprocess.CompletedProcess:
    prelude = "import sys\n" + "".join(f"sys.modules[{name!r}] = None\n" for name in BLOCKED)
    return subprocess.run(
        [sys.executable, "-c", prelude + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_every_gateway_module_imports_and_flies_a_cycle_without_torch_or_open3d():
    done = run_isolated("""
        import importlib, pkgutil
        import numpy as np
        import trustnav_gateway
        names = [m.name for m in pkgutil.iter_modules(trustnav_gateway.__path__)]
        for name in names:
            importlib.import_module(f"trustnav_gateway.{name}")
        from trustnav_gateway.setpoints import Plan
        from trustnav_gateway.supervisor import Supervisor, VehicleSnapshot
        t = np.arange(11)[:, None] * 0.1
        plan = Plan.from_arrays(10**18, 0.1, np.hstack([t, 0 * t, 0 * t + 1.5]), None)
        sup = Supervisor()
        vehicle = VehicleSnapshot(np.array([0.0, 0, 1.5]), np.zeros(3), True, True, "GUIDED", True)
        assert sup.offer(plan, 10**18, vehicle)
        assert sup.step(10**18 + 10**8, vehicle).action == "track"
        # The simulated vehicle the gateway tests fly needs neither either.
        importlib.import_module("trustnav_sim.mavlink_vehicle")
        importlib.import_module("trustnav_sim.cli_vehicle")
        heavy = [m for m in ("torch", "open3d") if sys.modules.get(m) is not None]
        assert not heavy, heavy
        print(sorted(names))
    """)
    assert done.returncode == 0, done.stderr
    modules = (
        "cli",
        "frames",
        "link",
        "occupancy",
        "protocol",
        "service",
        "setpoints",
        "supervisor",
    )
    for module in modules:
        assert module in done.stdout


def test_cli_module_is_light():
    done = run_isolated("""
        import trustnav_gateway.cli
        loaded = [m for m in ("pymavlink", "zenoh", "numpy") if m in sys.modules]
        print(loaded)
    """)
    assert done.returncode == 0, done.stderr
    assert "pymavlink" not in done.stdout and "zenoh" not in done.stdout
