#!/usr/bin/env bash
# bumpfit's one entry point for a fresh machine: sets everything up (idempotently), then runs.
#   bash run.sh demo [ARGS]     the orange-texture recovery demo (the main job)
#   bash run.sh test [ARGS]     the test suite (pytest)
#   bash run.sh bumpfit ARGS    any bumpfit command
# Set-up: the system LLVM library (Dr.Jit's CPU backend needs libLLVM >= 19), python3-venv,
# a virtual environment in .venv installed from requirements.lock, and bumpfit itself.
set -euo pipefail
cd "$(dirname "$0")"

log() { echo "[run.sh] $*" >&2; }

have_llvm19() {
    # any libLLVM whose file name carries a major version of 19 or newer
    local f v
    for f in /usr/lib/x86_64-linux-gnu/libLLVM* /usr/lib/aarch64-linux-gnu/libLLVM* /usr/lib/libLLVM*; do
        [ -e "$f" ] || continue
        v=$(basename "$f" | sed -nE 's/^libLLVM(-|\.so\.)([0-9]+).*/\2/p')
        [ -n "$v" ] && [ "$v" -ge 19 ] && return 0
    done
    return 1
}

apt_install() {
    if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null; then
        log "please install the Debian package(s): $* (needs root and apt-get)"; exit 1
    fi
    if [ ! -f /tmp/.bumpfit-apt-updated ]; then
        apt-get update -qq && touch /tmp/.bumpfit-apt-updated
    fi
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
}

if ! have_llvm19; then
    log "no libLLVM >= 19 found; installing Debian package libllvm19"
    apt_install libllvm19
fi
if ! python3 -c 'import venv, ensurepip' 2>/dev/null; then
    log "installing python3-venv"
    apt_install python3-venv python3-pip
fi

stamp=.venv/.bumpfit-installed
want=$(cat requirements.lock pyproject.toml | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    log "creating the virtual environment in .venv (first run only; about a minute)"
    python3 -m venv .venv
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -r requirements.lock
    .venv/bin/python -m pip install -q --no-deps -e .
    echo "$want" > "$stamp"
fi

cmd=${1:-}
[ $# -gt 0 ] && shift
case "$cmd" in
    demo)    exec .venv/bin/bumpfit demo "$@" ;;
    test)    exec .venv/bin/python -m pytest "$@" ;;
    bumpfit) exec .venv/bin/bumpfit "$@" ;;
    *)       echo "usage: bash run.sh demo|test|bumpfit [ARGS]" >&2; exit 2 ;;
esac
