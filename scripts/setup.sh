#!/usr/bin/env bash
# One-shot set-up on a fresh Debian machine (run as root, or with sudo available).
#  - libllvm19: Sionna RT's CPU backend (Dr.Jit LLVM); LLVM 14/15 crash the path solver.
#  - graphviz: the `dot` program behind fgraph.render.
#  - chromium: the headless browser that tests the self-contained HTML report.
#  - the project with every optional part; torch is pinned to the 2.13.0 CPU build.
set -euo pipefail
SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi
if command -v apt-get >/dev/null 2>&1; then
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libllvm19 graphviz chromium >/dev/null
fi
python3 -m pip install -q --upgrade pip >/dev/null 2>&1 || true
python3 -m pip install -q -e '.[all]'
