#!/usr/bin/env bash
# ntdm as a library: build the wheel, install it into a fresh venv that already has torch (the
# version .venv has) with only the core dependencies (no extras), and check there that torch was
# not replaced, that no extra came along, that `ntdm --help` and the README's Python example run,
# and that a command needing an extra says which. `make check-wheel` (and CI) runs it.
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
PY=.venv/bin/python

echo "[wheel] building"
"$PY" -m build --wheel --outdir "$work/dist" . >"$work/build.log" 2>&1 || { cat "$work/build.log"; exit 1; }
wheel=$(ls "$work"/dist/ntdm-*.whl)

echo "[wheel] fresh venv with torch $("$PY" -c 'import torch; print(torch.__version__)') installed first"
"$("$PY" -c 'import sys; print(sys._base_executable)')" -m venv "$work/venv"
V="$work/venv/bin/python"
torch_version=$("$PY" -c 'import torch; print(torch.__version__.split("+")[0])')
"$V" -m pip install -q --disable-pip-version-check --no-compile "torch==$torch_version"
before=$("$V" -W ignore -c 'import torch; print(torch.__version__)')  # -W: torch warns that numpy is not there yet

echo "[wheel] installing $(basename "$wheel") (core only)"
PIP_CONSTRAINT="$PWD/constraints.txt" "$V" -m pip install -q --disable-pip-version-check --no-compile "$wheel"
after=$("$V" -c 'import torch; print(torch.__version__)')
if [ "$before" != "$after" ]; then
    echo "[wheel] FAILED: installing ntdm replaced torch $before by $after" >&2
    exit 1
fi
"$V" - <<'PYEOF'
import importlib.util, sys
extras = [m for m in ("pybullet", "manifold3d", "skimage", "sklearn", "matplotlib") if importlib.util.find_spec(m)]
if extras:
    sys.exit(f"[wheel] FAILED: the core install brought optional packages: {extras}")
PYEOF

cd "$work"  # from here on the installed package, not the working tree
"$work/venv/bin/ntdm" --help >/dev/null
"$V" - "$OLDPWD/README.md" >readme_example.py <<'PYEOF'
import re, sys
blocks = re.findall(r"```python\n(.*?)```", open(sys.argv[1]).read(), re.S)
print(blocks[0])
PYEOF
"$V" -c 'import ntdm, sys; assert "site-packages" in ntdm.__file__, ntdm.__file__'
echo "[wheel] README example: $("$V" readme_example.py)"
if "$work/venv/bin/ntdm" make-data out 2>err.txt; then
    echo "[wheel] FAILED: ntdm make-data ran without the data extra" >&2
    exit 1
fi
grep -q "pip install 'ntdm\[data\]'" err.txt || { echo "[wheel] FAILED: no extra named in: $(cat err.txt)" >&2; exit 1; }
echo "[wheel] ok: torch $after kept, no extras installed, ntdm --help and the README example ran, make-data names ntdm[data]"
