#!/usr/bin/env bash
# Create (or refresh) the project's virtual environment at .venv with every pinned dependency
# and the five workspace packages installed editable. Idempotent: a no-op (< 1 s) when
# requirements*.txt, this script, setup.py and package.xml files are unchanged since the last successful run.
#
# Usage: bash scripts/setup.sh [--force] [--deps-only]
#   --force      reinstall even when the inputs are unchanged
#   --deps-only  install the pinned dependencies only (no workspace packages, no up-to-date marker);
#                the container build uses it to cache the dependency layer
# Environment:
#   PYTHON            interpreter that creates the venv (default python3, needs >= 3.10)
#   TORCH_INDEX_URL   extra index for torch only, e.g. https://download.pytorch.org/whl/cpu (the CPU build, a
#                     190 MB wheel; PyPI has the CUDA build: 530 MB + 15 nvidia-* wheels); unset: normal index
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv="$root/.venv"
py="${PYTHON:-python3}"
packages=(guidewire_common guidewire_sim fluoro_motion nav_policy fbg_shape guidewire_bringup)

force=0
deps_only=0
for arg in "$@"; do
  case "$arg" in
    --force) force=1 ;;
    --deps-only) deps_only=1 ;;
    -h|--help) sed -n '2,13p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "setup: unknown argument '$arg' (see --help)" >&2; exit 2 ;;
  esac
done

hash_inputs() {
  (cd "$root" && cat requirements.txt requirements-nodeps.txt scripts/setup.sh \
     ros_ws/src/*/setup.py ros_ws/src/*/package.xml) | sha256sum | cut -d' ' -f1
}
want=$(hash_inputs)
up_to_date() {
  [ "$force" = 0 ] && [ "$deps_only" = 0 ] && [ -x "$venv/bin/python" ] && [ -f "$venv/.gwnav-setup" ] \
    && [ "$(cat "$venv/.gwnav-setup")" = "$want" ]
}
if up_to_date; then
  echo "setup: .venv is up to date"
  exit 0
fi
# One setup at a time per checkout (concurrent test runs); re-check once we hold the lock.
if command -v flock >/dev/null; then
  exec 9>"${TMPDIR:-/tmp}/gwnav-setup-$(printf '%s' "$root" | sha256sum | cut -c1-16).lock"
  flock 9
  if up_to_date; then
    echo "setup: .venv is up to date"
    exit 0
  fi
fi
start=$SECONDS

if ! "$py" -c 'import sys; assert sys.version_info >= (3, 10)' 2>/dev/null; then
  echo "setup: need Python >= 3.10 (set PYTHON=...); found $("$py" --version 2>&1)" >&2
  exit 2
fi
# Debian's python3 has no venv/ensurepip without python3-venv.
if ! "$py" -c 'import ensurepip, venv' 2>/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing python3-venv"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null
  else
    echo "setup: $py lacks the venv module; install python3-venv" >&2
    exit 2
  fi
fi

rm -f "$venv/.gwnav-setup"   # a run that fails half-way must not leave an "up to date" marker behind
if [ -x "$venv/bin/python" ]; then
  echo "setup: refreshing $venv"
else
  echo "setup: creating $venv"
  "$py" -m venv "$venv"
fi
pip=("$venv/bin/python" -m pip --disable-pip-version-check)
# torch first, alone, so nothing resolves to a CUDA build.
torch_req=$(grep -E '^torch==' "$root/requirements.txt")
torch_index=()
if [ -n "${TORCH_INDEX_URL:-}" ]; then torch_index=(--extra-index-url "$TORCH_INDEX_URL"); fi
"${pip[@]}" install -q "${torch_index[@]}" "$torch_req"
"${pip[@]}" install -q -r "$root/requirements.txt"
"${pip[@]}" install -q --no-deps -r "$root/requirements-nodeps.txt"
if [ "$deps_only" = 1 ]; then
  echo "setup: dependencies installed (--deps-only, $((SECONDS - start)) s)"
  exit 0
fi
# Editable installs without build isolation need setuptools >= 64 (PEP 660) in the venv.
"$venv/bin/python" -c 'import setuptools, sys; sys.exit(int(setuptools.__version__.split(".")[0]) < 64)' \
  || "${pip[@]}" install -q 'setuptools>=64'
for p in "${packages[@]}"; do
  "${pip[@]}" install -q --no-deps --no-build-isolation -e "$root/ros_ws/src/$p"
done
# smoke: the stack imports (rclpy goes through the ros-wheels bootstrapper)
"$venv/bin/python" -c 'import rclpy, torch, numba, trimesh, gymnasium, stable_baselines3, rosbags, diffdrr.drr, guidewire_sim' \
  || { echo "setup: import check failed" >&2; exit 1; }
[ -x "$venv/bin/gwnav" ] || { echo "setup: $venv/bin/gwnav missing after install" >&2; exit 1; }
echo "$want" > "$venv/.gwnav-setup"
echo "setup: done in $((SECONDS - start)) s ($("$venv/bin/python" --version), torch $("$venv/bin/python" -c 'import torch; print(torch.__version__)'))"
