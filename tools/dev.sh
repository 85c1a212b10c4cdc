#!/usr/bin/env bash
# The project's commands.  Each sets up what it needs first (idempotent):
#   tools/dev.sh demo [DIR]   headless demo bake with real Blender (bpy 5.3); writes DIR (out/demo)
#   tools/dev.sh test         ruff, the kernel for every platform, the peer benchmark's test
#                             (in .venv-peer/), then the whole test suite on Blender 5.3 and on
#                             Blender 4.5 LTS (the solver's tests on numpy and on the kernel,
#                             the kernel required)
#   tools/dev.sh bench        the solver and in-Blender benchmarks (python -m benchmarks.solver,
#                             python -m benchmarks.addon)
#   tools/dev.sh build        one installable extension zip per platform in dist/ (Blender's
#                             builder, --split-platforms: each with the kernel's source and
#                             that platform's library alone)
#   tools/dev.sh setup        only create the environments in .venv/
#   tools/dev.sh kernel       the solver's compiled kernel for every platform
#                             (solver/kernel/bin/, with the pinned zig cc of .venv/build/)
#   tools/dev.sh cross        the kernel's parity driver under qemu-aarch64 and wine, and the
#                             macOS libraries' exported symbols (installs qemu-user, wine64)
#   tools/dev.sh peer [ARGS]  our solver against mink on the same humanoid (python -m
#                             benchmarks.peer), in its own .venv-peer/
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

find_python() {  # find_python 3.13 -> the path of an interpreter of that version
  local want="$1" full candidate
  if command -v pyenv >/dev/null 2>&1; then
    full="$(pyenv versions --bare 2>/dev/null | grep -E "^${want//./\\.}(\.|$)" | sort -V | tail -n 1)"
    if [ -n "$full" ] && [ -x "$(pyenv prefix "$full")/bin/python$want" ]; then
      echo "$(pyenv prefix "$full")/bin/python$want"; return 0
    fi
  fi
  candidate="$(command -v "python$want" || true)"
  if [ -n "$candidate" ] && "$candidate" -c 'import sys' 2>/dev/null; then
    echo "$candidate"; return 0
  fi
  echo "tools/dev.sh: no Python $want found (install it, e.g. 'pyenv install $want')" >&2
  return 1
}

make_venv() {  # make_venv DIR REQUIREMENTS PYTHON_VERSION -> DIR's python, built if stale
  local venv="$1" req="$2" version="$3" stamp
  stamp="$(sha256sum "$req" | cut -d' ' -f1)"
  if [ ! -f "$venv/.stamp" ] || [ "$(cat "$venv/.stamp")" != "$stamp" ]; then
    local py; py="$(find_python "$version")"
    echo "setting up $venv (Python $version, $(grep -m1 -E '^(bpy|mink|ziglang)' "$req"))" >&2
    rm -rf "$venv"
    "$py" -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req" \
      2> >(grep -v '^WARNING: Location' >&2) >&2
    echo "$stamp" > "$venv/.stamp"
  fi
  echo "$ROOT/$venv/bin/python"
}

ensure_venv() { make_venv ".venv/$1" "requirements/$1.txt" "$2"; }  # NAME PYTHON_VERSION
ensure_peer_venv() { make_venv .venv-peer requirements/peer.txt 3.13; }  # never .venv/

current() { ensure_venv blender-5.3 3.13; }
lts() { ensure_venv blender-4.5 3.11; }
build_env() { ensure_venv build 3.13; }  # the pinned compiler (ziglang)

run_tests() {  # run_tests PYTHON LABEL
  echo "== tests on $2 ==" >&2
  COUPLED_SPINE_REQUIRE_BPY=1 COUPLED_SPINE_REQUIRE_KERNEL=1 \
    "$1" -m pytest -q -p no:cacheprovider tests
}

build_kernel() {  # build_kernel [PLATFORM...]: the compiled kernel (up-to-date ones skipped)
  local py; py="$(build_env)"
  if [ "$#" -gt 0 ]; then "$py" tools/build_kernel.py build --targets "$@"
  else "$py" tools/build_kernel.py build; fi
}

cross_tools() {  # qemu-user and wine64 from the Debian packages, once
  if command -v qemu-aarch64 >/dev/null 2>&1 && command -v wine >/dev/null 2>&1; then return 0; fi
  echo "installing qemu-user and wine64 (apt-get)" >&2
  local sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq >/dev/null
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq qemu-user wine64 >/dev/null
}

case "${1:-}" in
  setup) current >/dev/null; lts >/dev/null; build_env >/dev/null ;;
  test)
    py_current="$(current)"; py_lts="$(lts)"; py_peer="$(ensure_peer_venv)"
    "$(dirname "$py_current")/ruff" check solver coupled_spine_addon benchmarks experiments tests tools
    build_kernel  # (every platform: the extension test checks each platform's zip)
    status=0
    echo "== the peer benchmark's test (mink, MuJoCo) ==" >&2
    COUPLED_SPINE_REQUIRE_PEER=1 "$py_peer" -m pytest -q -p no:cacheprovider \
      tests/benchmarks/test_peer.py || status=$?
    run_tests "$py_current" "Blender 5.3 (Python 3.13)" || status=$?
    run_tests "$py_lts" "Blender 4.5 LTS (Python 3.11)" || status=$?
    exit "$status" ;;
  demo) "$(current)" -m coupled_spine_addon demo --out "${2:-out/demo}" "${@:3}" ;;
  bench)
    py="$(current)"
    "$py" -m benchmarks.solver "${@:2}"
    "$py" -m benchmarks.addon "${@:2}" ;;
  build) build_kernel; "$(current)" tools/build_extension.py --output-dir dist ;;
  kernel) build_kernel ;;
  cross)
    cross_tools
    "$(current)" tools/build_kernel.py cross --zig-python "$(build_env)" ;;
  peer) "$(ensure_peer_venv)" -m benchmarks.peer "${@:2}" ;;
  *) sed -n '2,19p' "$0" >&2; exit 2 ;;
esac
