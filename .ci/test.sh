#!/usr/bin/env bash
# The test command of README.md: installs what the suite needs on a fresh Debian machine (the Mesa
# lavapipe Vulkan driver, so the shader tests run on a software GPU; strace, for the fault-injection
# tests; chromium, for the viewer's browser test), then runs every test in release mode with
# ACP_REQUIRE_GPU=1 and ACP_REQUIRE_BROWSER=1 so no shader or browser test can silently skip (and
# the strace tests cannot either).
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
# Debian's chromium: tests/view_browser.rs loads the `view` page in headless Chromium (no console
# errors, what is drawn, frames per second; a screenshot under target/view-test/).
if ! command -v chromium >/dev/null 2>&1; then
  echo "installing chromium ..."
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq chromium >/dev/null
fi
# The tables of README.md and docs/RESULTS.md are generated from docs/results/*.csv: stale ones fail.
python3 docs/tables.py --check
# The default's Figs. 11-12 tables (docs/results/*-default.md) are generated from the sweeps' CSVs.
for grid in uavs coverage; do
  python3 docs/results/default-grid.py "docs/results/$grid-default.csv" | diff -q - "docs/results/$grid-default.md" >/dev/null ||
    { echo "stale docs/results/$grid-default.md: rerun docs/results/default-grid.py"; exit 1; }
done
export ACP_REQUIRE_GPU=1
export ACP_REQUIRE_BROWSER=1
# tests/golden.rs compares with digests pinned per CPU feature set; on a set without pins it only
# checks that two runs agree (ACP_REQUIRE_GOLDEN=1 would fail instead; not set, since machines
# of this kind differ in CPU features).
cargo test --release --all-targets
# The Python bindings (python/, docs/PYTHON.md): README's install command in a fresh virtual
# environment, then pytest. The extension shares target/ (no second build of the crate's
# dependencies); the equivalence tests compare with the CLI binary built above and may not skip.
if ! python3 -c 'import venv, ensurepip' >/dev/null 2>&1; then
  echo "installing python3-venv ..."
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq python3 python3-venv python3-pip >/dev/null
fi
PYVENV="$PWD/target/py-venv"
rm -rf "$PYVENV"
python3 -m venv "$PYVENV"
CARGO_TARGET_DIR="$PWD/target" "$PYVENV/bin/pip" install -q "./python[test]"
ACP_GPU_BIN="$PWD/target/release/acp-gpu" ACP_REQUIRE_CLI=1 "$PYVENV/bin/python" -m pytest -q -rs python/tests
# The wheel (docs/PYTHON.md, "Wheels"): `maturin build --release` of the abi3 wheel for
# manylinux_2_28 (glibc >= 2.28: RHEL 8, Debian 10, Ubuntu 18.10 and later), linked by zig
# against glibc 2.28's symbols (its own target directory under target/, so the extension's
# dependencies compile once more), checked for that tag and glibc's newest symbol version,
# installed with pip into a fresh virtual environment whose PATH has no Rust toolchain, then
# one step of a VecEnv from it.
"$PYVENV/bin/pip" install -q "maturin==1.16.0" "ziglang==0.17.1"
rm -rf target/wheels
wheel_start=$(date +%s)
PATH="$PYVENV/bin:$PATH" CARGO_TARGET_DIR="$PWD/target" "$PYVENV/bin/maturin" build --release \
  --zig --compatibility manylinux_2_28 -m python/Cargo.toml --out target/wheels
echo "wheel built in $(( $(date +%s) - wheel_start )) s"
"$PYVENV/bin/python" - <<'PY'
import glob, re, zipfile
(whl,) = glob.glob("target/wheels/acp_gpu-*.whl")
assert whl.endswith("-cp38-abi3-manylinux_2_28_x86_64.whl"), whl
so = zipfile.ZipFile(whl).read("acp_gpu/_native.abi3.so")
versions = {tuple(map(int, v.split(b"."))) for v in re.findall(rb"GLIBC_([0-9]+\.[0-9]+)", so)}
assert max(versions) <= (2, 28), f"{whl} needs glibc {max(versions)}"
print("wheel tag and glibc symbols:", whl, "newest GLIBC_%d.%d" % max(versions))
PY
WHEELVENV="$PWD/target/py-venv-wheel"
rm -rf "$WHEELVENV"
python3 -m venv "$WHEELVENV"
env PATH=/usr/bin:/bin "$WHEELVENV/bin/pip" install -q target/wheels/acp_gpu-*.whl
(cd /tmp && env PATH=/usr/bin:/bin "$WHEELVENV/bin/python" -c '
import shutil, numpy as np, acp_gpu
assert shutil.which("cargo") is None and shutil.which("rustc") is None, "Rust on PATH"
assert "py-venv-wheel" in acp_gpu.__file__, acp_gpu.__file__
e = acp_gpu.VecEnv(num_envs=2)
e.reset()
obs, reward, done, info = e.step(np.zeros((2, e.num_uavs, 2), np.float32))
assert reward.shape[0] == 2, reward.shape
print("wheel:", acp_gpu.__file__)
')
ls target/wheels/
