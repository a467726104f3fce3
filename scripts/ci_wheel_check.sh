#!/usr/bin/env bash
# Non-editable install check (CI stage 3): build a wheel of this tree, install it into a clean venv and run what a
# new user runs first: `demo --help`, a one-epoch tiny `train` on a tiny simulated set, a tiny `reproduce` (the
# demo's pipeline), `hypes convert`, and
# `bench --quick`. Everything runs from a scratch folder, so the repository is never on sys.path: only the
# installed package (with its hypes YAMLs as package data) is used.
#   PY=python3.11 bash scripts/ci_wheel_check.sh      (KEEP=1 keeps the scratch folder)
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)
PY=${PY:-python3}
export PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1 MPLBACKEND=Agg
WORK=$(mktemp -d "${TMPDIR:-/tmp}/opencood_radar_wheel.XXXXXX")
if [ "${KEEP:-0}" = 1 ]; then echo "scratch folder: $WORK"; else trap 'rm -rf "$WORK"' EXIT; fi
start=$(date +%s)
stamp() { echo "== wheel check: $1: $(( $(date +%s) - start )) s"; }

# 1. the wheel, built from a copy of the tree (tracked and untracked-but-not-ignored files; no build/ or
#    egg-info left in the repository)
mkdir -p "$WORK/src" "$WORK/dist"
if git -C "$REPO" rev-parse >/dev/null 2>&1; then
  git -C "$REPO" ls-files -co --exclude-standard -z | (cd "$REPO" && tar --null -cf - -T -) | tar -xf - -C "$WORK/src"
else
  tar --exclude=./.venv --exclude=./.git -cf - . | tar -xf - -C "$WORK/src"
fi
"$PY" -m pip wheel -q --no-deps "$WORK/src" -w "$WORK/dist"
WHEEL=$(ls "$WORK"/dist/opencood_radar-*.whl)
echo "built $(basename "$WHEEL")"
"$PY" - "$WHEEL" <<'PY'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
yamls = [n for n in names if n.startswith("opencood_radar/hypes_yaml/") and n.endswith(".yaml")]
if "opencood_radar/hypes_yaml/tiny/where2comm_l.yaml" not in names:
    sys.exit("ERROR: the wheel has no opencood_radar/hypes_yaml/tiny/where2comm_l.yaml")
print(f"the wheel holds {len(yamls)} hypes YAMLs")
PY
stamp "wheel built"

# 2. a clean venv with the wheel (torch==2.13.0 resolves from the machine's package index / wheel cache)
"$PY" -m venv "$WORK/venv"
BIN="$WORK/venv/bin"
quiet() { "$@" 2>&1 | { grep -v "^WARNING: Location .* is ignored" || true; }; }   # the local index's noise
quiet "$BIN/pip" install -q torch==2.13.0
quiet "$BIN/pip" install -q "$WHEEL"
stamp "installed"

cd "$WORK"
"$BIN/python" - <<'PY'
import opencood_radar, opencood_radar.config.hypes_files as h
assert "site-packages" in opencood_radar.__file__, opencood_radar.__file__
assert "tiny" in h.hypes_groups() and h.shipped_hypes("tiny"), h.hypes_root()
print("installed package:", opencood_radar.__file__, "| hypes groups:", h.hypes_groups())
PY
"$BIN/opencood-radar" demo --help >/dev/null
echo "demo --help: ok"

# 3. a tiny simulated set and one epoch of the tiny Where2comm-L recipe (found by its shipped name)
for split in train validate test; do
  "$BIN/opencood-radar" simulate --out "$WORK/data" --split "$split" --scenarios 1 --frames 3 --cavs 2 \
    --no-camera --quiet --seed 1
done
stamp "simulated"
"$BIN/opencood-radar" train --hypes_yaml tiny/where2comm_l.yaml --data_dir "$WORK/data" --epochs 1 \
  --logs_dir "$WORK/logs" --device cpu --num_workers 0 --no_progress
ls "$WORK"/logs/*/config.yaml >/dev/null
stamp "one-epoch tiny train"

# 3b. the reproduce pipeline the demo runs, from the scratch folder (its presets name shipped hypes folders)
"$BIN/opencood-radar" reproduce --preset tiny --variants where2comm_l --weathers fog --epochs 1 --no_sweeps \
  --no_figures --no_progress --bootstrap 0 --device cpu --out "$WORK/repro" >/dev/null \
  || { echo "ERROR: reproduce --preset tiny failed outside the repository"; exit 1; }
test -s "$WORK/repro/tables/table4.md"
stamp "tiny reproduce"

# 4. the hypes converter on a Where2comm-structured file (a test fixture; its template comes from package data)
"$BIN/opencood-radar" hypes convert --src "$WORK/src/tests/test_tools/fixtures/w2c_dair_like.yaml" \
  --variant LR --template tiny --out "$WORK/converted.yaml" --build --strict >/dev/null \
  || { echo "ERROR: hypes convert failed"; exit 1; }
echo "hypes convert: ok"

# 5. the quick benchmark (reads the shipped tiny hypes group); a section or row that failed fails the check
"$BIN/opencood-radar" bench --quick --json "$WORK/bench.json" ${BENCH_ARGS:-}
"$BIN/python" - "$WORK/bench.json" <<'PY'
import json, sys
res = json.load(open(sys.argv[1]))
bad = []
for name, sec in res.items():
    if isinstance(sec, dict):
        if sec.get("error"):
            bad.append(f"{name}: {sec['error']}")
        for row in sec.get("rows", []) if isinstance(sec.get("rows"), list) else []:
            if isinstance(row, dict) and row.get("error"):
                bad.append(f"{name}/{row.get('variant', row.get('name', '?'))}: {row['error']}")
if bad:
    sys.exit("ERROR: bench --quick had failures:\n  " + "\n  ".join(bad))
print("bench --quick: every section and row ran")
PY
stamp "bench --quick"
echo "wheel check passed"
