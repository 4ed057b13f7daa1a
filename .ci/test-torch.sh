#!/usr/bin/env bash
# The torch-side Python tests (docs/PYTHON.md, "Torch, TorchRL, BenchMARL"), kept out of
# .ci/test.sh so that suite stays under 20 minutes; every change that touches python/ runs this
# too. It builds the CLI binary the equivalence tests compare with, installs the pinned
# torch/torchrl/tensordict/benchmarl of python/requirements-torch.txt in their own virtual
# environment (target/py-venv-torch; kept while the pins are unchanged, since PyPI's torch is a
# ~5 GB install), builds the bindings into it and runs the tests that need torch with
# ACP_REQUIRE_TORCH=1, so none of them can skip.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! python3 -c 'import venv, ensurepip' >/dev/null 2>&1; then
  echo "installing python3-venv ..."
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq python3 python3-venv python3-pip >/dev/null
fi
cargo build --release --bin acp-gpu
REQS=python/requirements-torch.txt
VENV="$PWD/target/py-venv-torch"
if ! cmp -s "$REQS" "$VENV/requirements-torch.txt"; then
  rm -rf "$VENV"
  python3 -m venv "$VENV"
  # PyTorch's CPU-only index first (torch without the CUDA packages); where it is unreachable,
  # PyPI's torch, which pulls the CUDA runtime packages (~5 GB) even for these CPU-only tests.
  echo "installing $(grep -c '^[a-z]' "$REQS") pinned packages of $REQS into $VENV ..."
  "$VENV/bin/pip" install -q --retries 1 --timeout 20 --index-url https://download.pytorch.org/whl/cpu \
    $(grep -E '^torch(vision)?==' "$REQS") >/dev/null 2>&1 ||
    echo "PyTorch's CPU index is unreachable: torch from PyPI (with its CUDA packages)"
  "$VENV/bin/pip" install -q -r "$REQS"
  cp "$REQS" "$VENV/requirements-torch.txt"
fi
# The bindings from this tree (rebuilt every run; the crate's dependencies come from target/),
# then the test extra (gymnasium, pettingzoo, pytest).
CARGO_TARGET_DIR="$PWD/target" "$VENV/bin/pip" install -q --force-reinstall --no-deps ./python
"$VENV/bin/pip" install -q "./python[test]"
ACP_GPU_BIN="$PWD/target/release/acp-gpu" ACP_REQUIRE_CLI=1 ACP_REQUIRE_TORCH=1 "$VENV/bin/python" -m pytest -q -rs \
  python/tests/test_torch_actor_closed_loop.py python/tests/test_torchrl.py python/tests/test_benchmarl.py \
  python/tests/test_ppo_example.py "python/tests/test_actor.py::test_torch_load_actor_matches_nn_dump"
