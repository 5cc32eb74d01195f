"""The harness is the one package that composes the simulator and the services: every module of every
service imports with trustnav_sim and trustnav_eval made unimportable (a sys.modules sentinel),
and without loading another service."""

import subprocess
import sys
import textwrap

import pytest

SERVICES = (
    "trustnav_camera",
    "trustnav_gateway",
    "trustnav_mapping",
    "trustnav_planner",
    "trustnav_reliability",
)


@pytest.mark.parametrize("package", SERVICES)
def test_service_modules_import_without_the_simulator_or_another_service(package) -> None:
    code = f"""
        import sys
        for name in ("trustnav_sim", "trustnav_eval"):
            sys.modules[name] = None  # `import` raises ImportError
        import importlib, pkgutil
        import {package} as package
        for module in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            importlib.import_module(module.name)
        others = [s for s in {SERVICES!r} if s != {package!r} and s in sys.modules]
        assert not others, others
    """
    done = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
