#!/usr/bin/env bash
# Sets up this checkout on a fresh machine: Debian packages, .venv, torch, every trustnav package.
#
#   scripts/setup.sh          runtime only
#   scripts/setup.sh --dev    plus the test and lint tools
#
# torch: torch==2.13.0 as pip resolves it (on the project's machines: the local CPU wheel). Another
# build comes from TRUSTNAV_TORCH_INDEX_URL, PyTorch's wheel index for it (see README, "GPU hosts").
# Other libraries: the versions in constraints.txt (TRUSTNAV_CONSTRAINTS=none: whatever pip picks).
# Re-running is cheap: packages are reinstalled only when a pyproject.toml changed.
set -euo pipefail
cd "$(dirname "$0")/.."

dev=0
for arg in "$@"; do
  case "$arg" in
    --dev) dev=1 ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) echo "setup: unknown argument $arg" >&2; exit 2 ;;
  esac
done

python=${PYTHON:-python3}
torch_spec=${TRUSTNAV_TORCH_SPEC:-torch==2.13.0}
# open3d's import needs libusb and the GL/X client libraries (present on desktops, not on slim images)
debian_packages=(libusb-1.0-0 libgl1 libegl1 libx11-6)

# The tests validate docker/compose.yaml with `docker-compose config` (no engine needed).
((dev)) && debian_packages+=(docker-compose)

missing=()
for pkg in "${debian_packages[@]}"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if ((${#missing[@]})); then
  echo "setup: installing Debian packages: ${missing[*]}"
  if [[ $(id -u) -eq 0 ]]; then
    apt-get update -qq && apt-get install -y -qq "${missing[@]}" >/dev/null
  elif command -v sudo >/dev/null; then
    sudo apt-get update -qq && sudo apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    echo "setup: please install ${missing[*]} (apt-get install ${missing[*]}) and re-run" >&2
    exit 1
  fi
fi

if [[ ! -x .venv/bin/python ]]; then
  echo "setup: creating .venv with $($python --version)"
  $python -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
fi
pip=(.venv/bin/python -m pip install -q --disable-pip-version-check)

stamp=.venv/.trustnav-setup
want=$( (cat pyproject.toml schemas/pyproject.toml services/*/pyproject.toml sim/pyproject.toml evaluation/pyproject.toml constraints.txt; echo "dev=$dev torch=$torch_spec constraints=${TRUSTNAV_CONSTRAINTS:-}") | sha256sum | cut -d' ' -f1)
if [[ -f $stamp && $(cat "$stamp") == "$want" ]]; then
  echo "setup: .venv is up to date"
  exit 0
fi

# torch first, so nothing below pulls a different (CUDA, several GB) build as a dependency.
if [[ -n ${TRUSTNAV_TORCH_INDEX_URL:-} ]]; then
  "${pip[@]}" "$torch_spec" --index-url "$TRUSTNAV_TORCH_INDEX_URL"
else
  "${pip[@]}" "$torch_spec"
fi

# The versions the project's figures were measured with (see constraints.txt).
constraints=()
[[ ${TRUSTNAV_CONSTRAINTS:-} != none ]] && constraints=(-c constraints.txt)

extras=""
((dev)) && extras="[dev]"
echo "setup: installing trustnav packages${extras:+ with dev tools}"
# setuptools' editable-install warnings are noise here; the log is shown when pip fails.
if ! "${pip[@]}" "${constraints[@]}" -e schemas -e services/vehicle_gateway -e services/mapping -e services/reliability \
  -e services/planner -e services/camera -e sim -e evaluation -e ".${extras}" 2>.venv/setup-pip.log; then
  cat .venv/setup-pip.log >&2
  exit 1
fi
echo "$want" > "$stamp"
echo "setup: done (.venv/bin/trustnav --help)"
