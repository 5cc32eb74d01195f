"""docker/: the compose file as the compose tool resolves it (no engine needed for `config`), and
by reading: services exist, GPU services reserve a GPU, the gateway image gets no torch/open3d,
the images install as scripts/setup.sh does."""

import os
import re
import shutil
import subprocess
import tomllib
from importlib.metadata import PackageNotFoundError, requires
from pathlib import Path

import pytest
import yaml
from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker" / "compose.yaml"
DOCKERFILE = ROOT / "docker" / "Dockerfile"
GPU_SERVICES = {"reliability", "planner"}
HEAVY = {"torch", "open3d"}


def _compose_command() -> list[str] | None:
    """`docker compose` (the plugin) or `docker-compose`, whichever is installed."""
    if shutil.which("docker"):
        probe = subprocess.run(["docker", "compose", "version"], capture_output=True, timeout=30)
        if probe.returncode == 0:
            return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    return None


def _pyprojects() -> dict[Path, dict]:
    paths = [ROOT / "pyproject.toml", *ROOT.glob("schemas/pyproject.toml")]
    paths += [*ROOT.glob("services/*/pyproject.toml"), *ROOT.glob("sim/pyproject.toml")]
    return {p.parent: tomllib.loads(p.read_text()) for p in paths}


def _declared_services() -> dict[str, Path]:
    """Service name -> the package directory whose pyproject declares it."""
    declared = {}
    for directory, project in _pyprojects().items():
        entries = project["project"].get("entry-points", {}).get("trustnav.services", {})
        declared.update(dict.fromkeys(entries, directory))
    return declared


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def _args(service: dict) -> dict[str, str]:
    return {k: str(v) for k, v in service.get("build", {}).get("args", {}).items()}


def _package_dirs(spec: str) -> list[tuple[Path, set[str]]]:
    """PACKAGES build argument -> (directory, extras) pairs."""
    dirs = []
    for word in spec.split():
        match = re.fullmatch(r"([^\[\]]+)(?:\[([^\]]+)\])?", word)
        assert match, f"cannot read package {word!r}"
        extras = set(match.group(2).split(",")) if match.group(2) else set()
        dirs.append(((ROOT / match.group(1)).resolve(), extras))
    return dirs


def _closure(spec: str) -> set[str]:
    """Every distribution an image with PACKAGES=spec installs: the local packages' declared
    dependencies (with the chosen extras), followed through the installed metadata of the rest."""
    by_name = {
        canonicalize_name(p["project"]["name"]): (d.resolve(), p) for d, p in _pyprojects().items()
    }
    by_dir = {d: (canonicalize_name(p["project"]["name"]), p) for d, p in by_name.values()}
    todo: list[tuple[str, set[str]]] = []
    for directory, extras in _package_dirs(spec):
        assert directory in by_dir, f"{directory} is not a trustnav package directory"
        todo.append((by_dir[directory][0], extras))
    seen: set[str] = set()
    while todo:
        name, extras = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        if name in by_name:
            project = by_name[name][1]["project"]
            deps = list(project.get("dependencies", []))
            for extra in extras:
                assert extra in project.get("optional-dependencies", {}), f"{name} has no [{extra}]"
                deps += project["optional-dependencies"][extra]
        else:
            try:
                deps = requires(name) or []
            except PackageNotFoundError:
                continue  # not installed here (e.g. pyrealsense2): its own name is still counted
        for dep in deps:
            requirement = Requirement(dep)
            if requirement.marker and not requirement.marker.evaluate({"extra": ""}):
                continue
            todo.append((canonicalize_name(requirement.name), set(requirement.extras)))
    return seen


def test_compose_config_resolves(tmp_path) -> None:
    command = _compose_command()
    if command is None:
        pytest.skip("neither `docker compose` nor `docker-compose` is on the PATH")
    env = {**os.environ, "TRUSTNAV_ROUTER_HOST": "10.1.2.3", "TRUSTNAV_CHECKPOINTS": str(tmp_path)}
    result = subprocess.run(
        [*command, "-f", str(COMPOSE), "--profile", "vehicle", "--profile", "sim", "config"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    resolved = yaml.safe_load(result.stdout)["services"]
    assert set(resolved) == set(yaml.safe_load(COMPOSE.read_text())["services"])
    gateway_env = resolved["vehicle_gateway"]["environment"]
    assert gateway_env["TRUSTNAV_BUS_CONNECT"] == '["tcp/10.1.2.3:7447"]'
    mounts = [str(v) for v in resolved["planner"]["volumes"]]
    assert any(str(tmp_path) in m and "/checkpoints" in m for m in mounts), mounts


def test_every_service_exists_and_runs_trustnav_service(compose) -> None:
    declared = _declared_services()
    for name, service in compose["services"].items():
        if name == "router":
            continue
        assert name in declared, f"compose service {name} is no trustnav.services entry point"
        assert service["command"][:3] == ["trustnav", "service", name], name
        args = _args(service)
        assert name in args["SERVICES"].split(), f"{name}: the image build does not check it"
        dirs = [d for d, _ in _package_dirs(args["PACKAGES"])]
        assert declared[name].resolve() in dirs, f"{name}'s image lacks {declared[name]}"
        assert ROOT.resolve() in dirs, f"{name}'s image lacks the trustnav CLI (.)"
        assert service["network_mode"] == "host", name
        assert "7447" in service["environment"]["TRUSTNAV_BUS_CONNECT"], name


def test_router_is_upstream_zenoh_matching_the_python_binding(compose) -> None:
    router = compose["services"]["router"]
    image, _, tag = router["image"].partition(":")
    assert image == "eclipse/zenoh"
    version = re.fullmatch(r"\$\{ZENOH_VERSION:-([0-9.]+)\}", tag).group(1)
    schemas = tomllib.loads((ROOT / "schemas" / "pyproject.toml").read_text())
    (zenoh_dep,) = [d for d in schemas["project"]["dependencies"] if d.startswith("eclipse-zenoh")]
    assert version in SpecifierSet(str(Requirement(zenoh_dep).specifier))
    assert f"ARG ZENOH_VERSION={version}" in DOCKERFILE.read_text()
    assert "tcp/0.0.0.0:7447" in router["command"]
    assert router["network_mode"] == "host"


def test_gpu_services_reserve_a_gpu_on_a_cuda_base(compose) -> None:
    for name, service in compose["services"].items():
        devices = service.get("deploy", {}).get("resources", {}).get("reservations", {})
        devices = devices.get("devices", [])
        args = _args(service)
        if name in GPU_SERVICES:
            assert any(d["driver"] == "nvidia" and "gpu" in d["capabilities"] for d in devices)
            assert "nvidia/cuda" in args["BASE_IMAGE"], name
            assert args["TORCH_SPEC"].startswith("${TRUSTNAV_TORCH_SPEC:-torch=="), name
        else:
            assert not devices, f"{name} reserves a GPU it does not use"
            if name != "router":
                assert args["BASE_IMAGE"] == "python:3.11-slim", name
                assert not args.get("TORCH_SPEC"), name


def test_gateway_image_installs_no_torch_or_open3d(compose) -> None:
    args = _args(compose["services"]["vehicle_gateway"])
    assert not args.get("TORCH_SPEC")
    assert "nvidia" not in args["BASE_IMAGE"]
    assert not HEAVY & _closure(args["PACKAGES"]), "the gateway image would pull torch/open3d"
    assert set(args["FORBID"].split()) >= HEAVY, "the build must check it"
    # The Dockerfile installs torch only when TORCH_SPEC is given.
    text = DOCKERFILE.read_text()
    lines = text.splitlines()
    torch_lines = [line for line in lines if "torch" in line.lower() and "pip install" in line]
    assert torch_lines and all("$TORCH_SPEC" in line for line in torch_lines)
    assert "open3d" not in re.sub(r"(?m)^#.*$", "", text)


def test_images_have_what_their_packages_load(compose) -> None:
    for name, service in compose["services"].items():
        if name == "router":
            continue
        args = _args(service)
        closure = _closure(args["PACKAGES"])
        debian = set(args.get("DEBIAN_PACKAGES", "").split())
        if "open3d" in closure:
            # The README's Debian package for open3d, plus the GL/X11 libraries a slim base lacks.
            assert {"libusb-1.0-0", "libgl1", "libegl1", "libx11-6"} <= debian, name
        if "torch" in closure:
            assert name in GPU_SERVICES, f"{name} pulls torch into a slim image"
        for module in set(args.get("FORBID", "").split()):
            assert canonicalize_name(module) not in closure, f"{name} forbids what it installs"


def _targets(service: dict) -> set[str]:
    """Container paths of a service's volumes (host side may be a ${VAR:-default})."""
    return {re.sub(r"\$\{[^}]*\}", "HOST", v).split(":")[1] for v in service.get("volumes", [])}


def test_volumes_for_checkpoints_and_recordings(compose) -> None:
    services = compose["services"]
    for name in GPU_SERVICES:
        assert "/checkpoints" in _targets(services[name]), name
    recorder = services["recorder"]
    assert "/recordings" in _targets(recorder)
    output = recorder["command"][recorder["command"].index("--output") + 1]
    assert output.startswith("/recordings/")


def _dockerfile_runs() -> list[str]:
    joined = re.sub(r"\\\n", "", DOCKERFILE.read_text())
    return [line[4:] for line in joined.splitlines() if line.startswith("RUN ")]


def test_dockerfile_follows_setup_order_and_its_shell_parses() -> None:
    runs = _dockerfile_runs()
    order = ["apt-get install", "-m venv", "$TORCH_SPEC", "$targets"]
    positions = [next(i for i, run in enumerate(runs) if marker in run) for marker in order]
    assert positions == sorted(positions), "Debian, venv, torch, packages: setup.sh's order"
    setup = (ROOT / "scripts" / "setup.sh").read_text()
    readme_debian = re.search(r"debian_packages=\(([^)]*)\)", setup).group(1).split()
    sim_args = _args(yaml.safe_load(COMPOSE.read_text())["services"]["sim_vehicle"])
    assert set(readme_debian) <= set(sim_args["DEBIAN_PACKAGES"].split())
    for run in runs:
        script = re.sub(r"^(--mount=\S+\s+)+", "", run)
        result = subprocess.run(["sh", "-n", "-c", script], capture_output=True, text=True)
        assert result.returncode == 0, f"{script[:80]}...: {result.stderr}"


def test_build_context_ignores_local_state() -> None:
    text = (ROOT / "docker" / "Dockerfile.dockerignore").read_text()
    ignore = [line.strip() for line in text.splitlines() if line.strip() and line[0] != "#"]
    assert ignore[0] == "*", "allow-list: start from nothing"
    assert "!.venv" not in ignore and "!runs" not in ignore
    for needed in ("schemas/", "services/", "sim/", "trustnav/", "pyproject.toml"):
        assert f"!{needed}" in ignore
