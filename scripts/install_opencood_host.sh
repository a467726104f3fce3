#!/usr/bin/env bash
# Create (or reuse) a "host" virtual environment holding the real OpenCOOD (PyPI: opencoodx==0.1.19)
# next to opencood_radar, so that OpenCOOD's own factories and tools can run our radar models.
#
#   bash scripts/install_opencood_host.sh [VENV_DIR]        (default VENV_DIR: ./.venv-host)
#
# Environment: PYTHON (interpreter used to create the venv, default python3),
#              SKIP_APT=1 (do not apt-get libusb-1.0-0; open3d then fails to import if it is missing).
# Idempotent: every step checks whether it is already done. Fails loudly (set -euo pipefail) and
# prints each step. See docs/host.md ("OpenCOOD facts our code relies on") for why each fix exists.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${1:-$REPO/.venv-host}"
case "$VENV" in /*) ;; *) VENV="$PWD/$VENV" ;; esac   # absolute: later steps cd elsewhere
PYTHON="${PYTHON:-python3}"
TORCH_VERSION="2.13.0"
OPENCOOD_VERSION="0.1.19"
SPCONV_VERSION="2.3.8"
T0=$(date +%s)

step() { printf '\n[install_opencood_host] %s\n' "$*"; }
die() { printf '\n[install_opencood_host] ERROR: %s\n' "$*" >&2; exit 1; }

# 1. Debian libusb (open3d, imported by OpenCOOD's visualisation utilities, links against it).
if [ "${SKIP_APT:-0}" != "1" ]; then
  if dpkg -s libusb-1.0-0 >/dev/null 2>&1; then
    step "libusb-1.0-0 already installed"
  else
    command -v apt-get >/dev/null || die "apt-get not found; install the Debian package libusb-1.0-0 by hand or set SKIP_APT=1"
    step "apt-get update && apt-get install -y libusb-1.0-0"
    SUDO=""; [ "$(id -u)" != "0" ] && SUDO="sudo"
    $SUDO apt-get update
    $SUDO apt-get install -y --no-install-recommends libusb-1.0-0
  fi
fi

# 2. The venv.
if [ -x "$VENV/bin/python" ]; then
  step "reusing venv $VENV ($("$VENV/bin/python" -V 2>&1))"
else
  step "creating venv $VENV with $PYTHON ($("$PYTHON" -V 2>&1))"
  "$PYTHON" -m venv "$VENV"
fi
PY="$VENV/bin/python"
PIP=("$PY" -m pip)

# Constraints keep every later resolution on the CPU torch we install first (opencoodx's
# requirements must not drag torch to another (CUDA) build), on a matplotlib that still has cm.get_cmap,
# and on numpy 1.x (OpenCOOD 0.1.19 uses np.Inf, removed in numpy 2.0, in pcd_utils.downsample_lidar_minimum,
# which every OpenCOOD dataset's __getitem__ calls).
CONSTRAINTS="$VENV/opencood_host_constraints.txt"
cat > "$CONSTRAINTS.tmp" <<EOF
torch==$TORCH_VERSION
matplotlib<3.9
numpy<2
EOF
mv "$CONSTRAINTS.tmp" "$CONSTRAINTS"
step "constraints file $CONSTRAINTS: $(tr '\n' ' ' < "$CONSTRAINTS")"

# 3. torch (CPU build; on this machine kind pip finds it on local disk) and our own core dependencies.
step "pip install torch==$TORCH_VERSION and opencood_radar's dependencies"
"${PIP[@]}" install -c "$CONSTRAINTS" "torch==$TORCH_VERSION" "numpy<2" pyyaml shapely "matplotlib<3.9" \
  pypcd4 miepython tqdm pillow pytest

# 4. OpenCOOD itself, with torch pinned in the same resolution.
step "pip install opencoodx==$OPENCOOD_VERSION spconv==$SPCONV_VERSION cython setuptools (torch pinned)"
"${PIP[@]}" install -c "$CONSTRAINTS" "opencoodx==$OPENCOOD_VERSION" "torch==$TORCH_VERSION" "matplotlib<3.9" \
  "spconv==$SPCONV_VERSION" cython setuptools

SITE="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
[ -d "$SITE/opencood" ] || die "opencood not found in $SITE after pip install opencoodx"

# 5. OpenCOOD's Cython extension, built in place inside site-packages.
if ls "$SITE"/opencood/utils/box_overlaps*.so >/dev/null 2>&1 && "$PY" -c "import opencood.utils.box_overlaps" 2>/dev/null; then
  step "opencood/utils/box_overlaps extension already built"
else
  [ -f "$SITE/opencood/utils/box_overlaps.pyx" ] || die "$SITE/opencood/utils/box_overlaps.pyx missing"
  step "building opencood/utils/box_overlaps.pyx in place in $SITE"
  BUILD_TMP="$(mktemp -d)"
  (cd "$SITE" && "$PY" - build_ext --inplace --build-temp "$BUILD_TMP" <<'EOF'
import numpy
from setuptools import Extension, setup
from Cython.Build import cythonize
setup(name="opencood_box_overlaps", script_args=None,
      ext_modules=cythonize([Extension("opencood.utils.box_overlaps", ["opencood/utils/box_overlaps.pyx"],
                                       include_dirs=[numpy.get_include()])], language_level=3))
EOF
  )
  rm -rf "$BUILD_TMP"
fi

# 6. opencood_radar itself: editable install once setup.py/pyproject exists, else a .pth path entry.
if [ -f "$REPO/setup.py" ] || [ -f "$REPO/pyproject.toml" ]; then
  step "pip install -e $REPO (no dependency changes)"
  rm -f "$SITE/opencood_radar_repo.pth"
  "${PIP[@]}" install -c "$CONSTRAINTS" --no-deps -e "$REPO"
else
  step "no setup.py yet: adding $REPO to the venv's path ($SITE/opencood_radar_repo.pth)"
  echo "$REPO" > "$SITE/opencood_radar_repo.pth"
fi

# 7. Check.
step "checking the host environment"
"$PY" - <<'EOF'
import torch, numpy, matplotlib, spconv, opencood
from opencood.utils import box_overlaps  # the Cython extension
import opencood.tools.train_utils, opencood.data_utils.datasets, opencood.hypes_yaml.yaml_utils
import opencood_radar
if not torch.__version__.startswith("2.13.0"):
    raise SystemExit(f"torch was changed to {torch.__version__}; expected 2.13.0")
print(f"torch {torch.__version__} (cuda build: {torch.version.cuda}), numpy {numpy.__version__}, "
      f"matplotlib {matplotlib.__version__}, spconv {spconv.__version__}, opencood at {opencood.__file__}")
print(f"opencood_radar at {opencood_radar.__file__}")
EOF
T1=$(date +%s)
SIZE="$(du -sh "$VENV" | cut -f1)"
step "done in $((T1 - T0)) s; venv $VENV is $SIZE"
step "run the host tests with: $VENV/bin/python -m pytest $REPO/tests/test_host -q"
