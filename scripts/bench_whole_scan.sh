#!/usr/bin/env bash
# The pipeline on one large synthetic scan, stage by stage, with the wall time and the peak memory
# (GNU time's maximum resident set) of each stage: the figures of BENCHMARKS.md, "Whole scans".
#
#   bash scripts/bench_whole_scan.sh NX,NY,NZ WORK_DIR [ELEMENT_SIZE] [ROI_CELLS]
#
# synth --fast writes the u8 scan slab by slab; lattice runs on it whole (--downsample auto); cell
# on a central ROI; register on the cell folder (f from the cell, the scan read by plane ranges);
# segment on the cell; transport of the cell's model (in the ROI's coordinates, moved by the ROI's
# start) into the whole scan's registration; export with EXPORT=1. STOP_AFTER_CELL=1 stops after
# cell; REGISTER_ARGS adds options to register. Needs GNU time (/usr/bin/time).
set -euo pipefail
shape=${1:?shape NX,NY,NZ}
work=${2:?work folder}
element=${3:-24,24,24}
bin=${WEAVEMAP:-target/release/weavemap}
mkdir -p "$work"
IFS=, read -r nx ny nz <<<"$shape"
voxels=$((nx * ny * nz))
stage() {
  local name=$1
  shift
  local t0
  t0=$(date +%s.%N)
  /usr/bin/time -f "%M" -o "$work/$name.rss" "$@" >"$work/$name.out" 2>"$work/$name.err" || {
    echo "$name failed:"
    tail -5 "$work/$name.err"
    exit 1
  }
  local t1
  t1=$(date +%s.%N)
  local kb
  kb=$(tail -1 "$work/$name.rss")
  python3 - "$name" "$t0" "$t1" "$kb" "$voxels" <<'PY'
import sys
name, t0, t1, kb, n = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
print(f"| {name} | {t1 - t0:.1f} s | {kb / 1024:.0f} MiB | {kb * 1024 / n:.2f} B/voxel |")
PY
}
echo "scan $shape ($((voxels / 1000000)) M voxels, u8), elements $element"
echo "| stage | wall | peak RSS | per voxel |"
echo "|---|---|---|---|"
stage synth "$bin" -q synth --preset demo --shape "$shape" --fast --dtype u8 --out "$work/synth"
stage lattice "$bin" -q lattice "$work/synth/real.tif" --out "$work/lattice"
# The cell from a central ROI of at most 400 × 160 × 400 voxels.
rx=$((nx < 400 ? nx : 400)); ry=$((ny < 160 ? ny : 160)); rz=$((nz < 400 ? nz : 400))
x0=$(((nx - rx) / 2)); y0=$(((ny - ry) / 2)); z0=$(((nz - rz) / 2))
# The lattice in the ROI's coordinates.
python3 -c "
import json
l = json.load(open('$work/lattice/lattice.json'))
o = l.get('origin', [0, 0, 0])
json.dump({'vectors': l['vectors'], 'origin': [o[0] - $x0, o[1] - $y0, o[2] - $z0]}, open('$work/cell_lattice.json', 'w'))"
stage cell "$bin" -q cell "$work/synth/real.tif" --roi "$x0:$((x0 + rx)),$y0:$((y0 + ry)),$z0:$((z0 + rz))" \
  --lattice "$work/cell_lattice.json" --out "$work/cell"
if [ "${STOP_AFTER_CELL:-0}" = 1 ]; then
  exit 0
fi
stage register "$bin" -v register "$work/cell" "$work/synth/real.tif" --element-size "$element" ${REGISTER_ARGS:-} --out "$work/register"
grep -E "Gauss-Newton iterations|solver:" "$work/register.err" | sed 's/^/    /' || true
stage segment "$bin" -q segment "$work/cell" --out "$work/segment"
stage transport "$bin" transport "$work/segment/cell_yarns.json" "$work/register" --out "$work/transport"
grep -E "^model " "$work/transport.err" | sed 's/^/    /' || true
if [ "${EXPORT:-0}" = 1 ]; then
  stage export "$bin" -q export "$work/transport" --out "$work/export"
fi
