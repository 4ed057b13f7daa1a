#!/usr/bin/env bash
# The test command of README.md: installs what the suite needs on a fresh Debian machine (the Mesa
# lavapipe Vulkan driver, so the shader tests run on a software GPU; strace, for the fault-injection
# tests), then runs every test in release mode with ACP_REQUIRE_GPU=1 so no shader test can
# silently skip (and the strace tests cannot either).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then
  echo "installing mesa-vulkan-drivers (lavapipe) ..."
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
fi
# strace injects the faults of tests/rundir.rs (a failing or killing rename at each commit point).
if ! command -v strace >/dev/null 2>&1; then
  echo "installing strace ..."
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq strace >/dev/null
fi
export ACP_REQUIRE_GPU=1
cargo test --release --all-targets
