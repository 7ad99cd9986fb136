#!/usr/bin/env bash
# Set up ntdm on a fresh machine: libLLVM >= 16 for Dr.Jit, a .venv with torch and the package in
# editable mode. Idempotent; `make setup` (and so `make test`/`make demo`) runs it.
#   NTDM_TORCH=cpu  (default) the pinned CPU build of torch;
#   NTDM_TORCH=cuda the same torch version as a CUDA build, from TORCH_INDEX (default
#                   https://download.pytorch.org/whl/cu128; pick the tag that matches the driver),
#                   for a machine with an NVIDIA GPU: `make setup NTDM_TORCH=cuda`.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

# ---- libLLVM >= 16 (Dr.Jit's CPU backend; libLLVM 15 crashes inside the JIT) ----
if ! "$PY" ntdm/_llvm.py >/dev/null 2>&1; then
    SUDO=""
    if [ "$(id -u)" != 0 ] && command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then SUDO=sudo; fi
    if command -v apt-get >/dev/null 2>&1 && { [ "$(id -u)" = 0 ] || [ -n "$SUDO" ]; }; then
        echo "[setup] no libLLVM >= 16 found; installing Debian's libllvm19 with apt-get"
        $SUDO apt-get update -qq
        pkg=""
        for v in 19 20 18 17 16; do
            if apt-cache show "libllvm$v" >/dev/null 2>&1; then pkg="libllvm$v"; break; fi
        done
        if [ -z "$pkg" ]; then
            echo "[setup] apt has no libllvm16..20 package." >&2
        else
            DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "$pkg" >/dev/null
        fi
    fi
    if ! "$PY" ntdm/_llvm.py >/dev/null; then
        echo "[setup] ERROR: install libLLVM >= 16 (Debian/Ubuntu: apt-get install -y libllvm19)," >&2
        echo "[setup]        or set DRJIT_LIBLLVM_PATH to a libLLVM.so of version >= 16, then rerun." >&2
        exit 1
    fi
fi
echo "[setup] libLLVM: $("$PY" ntdm/_llvm.py)"

# ---- Python environment ----
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
# pip byte-compiles what it installs on one core (~30 s for torch alone); compileall below does
# it on every core afterwards, with the same result.
NOCOMPILE=--no-compile
# torch first and pinned: an unpinned torch in a fresh venv pulls a several-GB CUDA build.
TORCH_VERSION=2.13.0
case "${NTDM_TORCH:-cpu}" in
    cpu)
        .venv/bin/python -m pip install -q --disable-pip-version-check $NOCOMPILE "torch==$TORCH_VERSION"
        ;;
    cuda)
        INDEX=${TORCH_INDEX:-https://download.pytorch.org/whl/cu128}
        if ! .venv/bin/python -c 'import torch, sys; sys.exit(torch.version.cuda is None)' 2>/dev/null; then
            echo "[setup] installing the CUDA build of torch $TORCH_VERSION from $INDEX"
            .venv/bin/python -m pip install -q --disable-pip-version-check $NOCOMPILE --force-reinstall --no-deps \
                --index-url "$INDEX" "torch==$TORCH_VERSION"
        fi
        ;;
    *)
        echo "[setup] ERROR: NTDM_TORCH must be cpu or cuda, got '$NTDM_TORCH'" >&2
        exit 1
        ;;
esac
.venv/bin/python -m pip install -q --disable-pip-version-check $NOCOMPILE -e '.[test]'
# Exits 1 for torch's files in newer-Python syntax (testing/_internal/py312_intrinsics.py), which
# pip's own compilation skips silently too.
.venv/bin/python -m compileall -q -j 0 .venv/lib/python*/site-packages >/dev/null 2>&1 || true
echo "[setup] ready: $(.venv/bin/python -c 'import torch, mitsuba, drjit; print("torch", torch.__version__, "| GPU:", torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none", "| mitsuba", mitsuba.__version__, "| drjit", drjit.__version__)')"
