#!/usr/bin/env bash
# Acceptance 4 of the calibration, second half (ctest label `slow`; ~7 min at load 6 on 2 cores,
# ~25 min at load 15, mostly the cell pre-rendering its 800 × 400 frames): the automatic
# two-phase procedure runs against the simulated robot and camera through the real drivers over
# loopback and writes the cell calibration file; cfrp-inspectd then scans the simulated cell
# (Three Hills, UD 30°) configured with that file ([sensor] cell_calibration), and the fibre
# azimuth error of the fused map against the simulator's field (evaluation side only: the daemon
# never sees it) must be as small as that of the same scan with the true hand-eye in the config.
#
# Bound: the median azimuth error with the written file ≤ that with the true hand-eye + 0.5°,
# the mean ≤ the true one's + 0.75°, and both means ≤ 3°. The file's hand-eye is within
# 0.01 mm / 0.002° of the truth (tests/calib/auto_loopback_test.cc); what differs between two
# scans is which frame sets the daemon fuses (under load it drops whole sets, counted as
# worker_queue_full): measured 0.1–0.35° apart run to run. A hand-eye a few degrees off about the
# optical axis, a wrong convention of T_flange_camera (inverted, axes swapped) or a mis-assigned
# LED (a multiple of 45° with 8 LEDs) is outside the bound.
#
# The fake GigE Vision cameras bind 127.0.0.1:3956 (GVCP): two at once on one host conflict.
# The check runs in its own network namespace (unshare --net, loopback up) when it can; otherwise
# it runs on the host's loopback (ctest serialises it with RESOURCE_LOCK aravis).
#
# Usage: calibrated_scan_check.sh BIN_DIR [WORK_DIR]
# Exit 0: pass, 1: fail, 77: could not judge (no python3, or the daemon fused < 3 sets because
# the machine was too loaded: it connects to the camera seconds late, or its workers fall behind).
set -euo pipefail
bin=$(cd "$1" && pwd)
command -v python3 > /dev/null || { echo "skip: python3 is needed to read the reports" >&2; exit 77; }
work=${2:-${TMPDIR:-/tmp}/cfrp-calibrated-scan-$$}

if [ -z "${CFRP_CHECK_NETNS:-}" ]; then
  export CFRP_CHECK_NETNS=1
  for ns in "unshare --net" "unshare --user --map-root-user --net"; do
    if $ns true 2>/dev/null; then
      exec $ns bash -c 'ip link set lo up && exec "$0" "$@"' "$0" "$bin" "$work"
    fi
  done
  echo "note: no network namespace available; running on the host's loopback" >&2
fi

rm -rf "$work"
mkdir -p "$work"
cd "$work"
fail() {
  echo "FAIL: $*" >&2
  exit 1
}

# 1. The automatic procedure through the real drivers (robot motion client, Aravis), with the
#    simulated scanning cell's hand-eye as the hidden truth; writes cell-calibration.toml.
echo "== calibration (eval calib --robot loopback --camera aravis)"
"$bin/cfrp-inspect" eval calib --robot loopback --camera aravis --starts 1 --placements vertical \
  --phase2-grid 0 --seed 3 --hand-eye-truth sim-cell --out cell-calibration.toml \
  --json calib.json > calib.log 2>&1 || { cat calib.log; fail "eval calib"; }
grep -E "start 1:|refined" calib.log | sed 's/^.*\r//'
[ -s cell-calibration.toml ] || fail "no cell calibration file written"

# Truth for scoring only (evaluation side).
"$bin/cfrp-inspect" sim field --part three_hills --field ud30 --out truth-field.ply > /dev/null

# 2. A daemon scan of the simulated cell; $1 = name, $2 = the [sensor] lines giving the hand-eye.
scan() {
  local name=$1 hand_eye=$2 dir="$work/$1"
  local port=$((30000 + RANDOM % 20000))
  mkdir -p "$dir"
  cp cell-calibration.toml "$dir/"
  cat > "$dir/cfrp-inspect.toml" <<EOF
[service]
cell = "calibrated-scan"
store = "scans.db"
report_dir = "reports"
[sensor]
file = "sensor.toml"
$hand_eye
[[part]]
name = "three_hills"
procedural = "three_hills"
[part.T_base_part]
xyz_mm = [1100.0, 0.0, 350.0]
q_wxyz = [0.7071067811865476, 0.0, 0.0, 0.7071067811865476]
[camera]
id = "127.0.0.1"
[pose]
bind_address = "127.0.0.1"
port = $port
robot_address = "127.0.0.1"
[illumination]
led_index = "device-time"
[dds]
interface_address = "127.0.0.1"
multicast = false
peers = ["127.0.0.1"]
discovery_tag = "calibrated-scan-$$-$name"
EOF
  (
    cd "$dir"
    # --seconds = --prerender-s: the camera loops its pre-rendered frames, and a looped frame's
    # image no longer matches the pose stream (which goes on along the path).
    "$bin/cfrp-inspect" sim cell --part three_hills --field ud30 --path coverage --speed-mps 0.1 \
      --prerender-s 4 --seconds 4 --pose-port "$port" --sensor-out sensor.toml > cell.log 2>&1 &
    local cell=$!
    until grep -q "live cell" cell.log; do
      kill -0 $cell 2> /dev/null || { cat cell.log; exit 1; }
      sleep 0.1
    done
    "$bin/cfrp-inspectd" --config cfrp-inspect.toml --scan three_hills --auto-stop-idle-s 1.5 \
      --exit-after-scan > daemon.log 2>&1 || { tail -20 daemon.log; exit 1; }
    wait $cell || true
    grep -E "pre-rendered|served" cell.log
    # Too few sets fused says the machine was too loaded (the daemon connected late, or its
    # workers fell behind), not that the calibration is wrong: inconclusive, exit 77 (skipped).
    python3 -c "
import json, sys
d = json.load(open('reports/scan-1/report.json'))
if d['sets_fused'] < 3:
    print(f\"inconclusive: {d['sets_fused']} sets fused ({d['frames_in']} frames in, \"
          f\"{d['frames_paired']} paired, dropped {d['dropped']}): machine too loaded\")
    sys.exit(77)" || exit $?
    "$bin/cfrp-inspect" report --store scans.db --out report --nominal "$work/truth-field.ply" \
      --tolerance-deg 2 > report.log 2>&1 || { cat report.log; exit 1; }
  ) || {
    local rc=$?
    if [ $rc -eq 77 ]; then
      echo "SKIP: scan '$name' inconclusive" >&2
      exit 77
    fi
    fail "scan '$name'"
  }
}

echo "== daemon scan with the written file ([sensor] cell_calibration)"
scan written 'cell_calibration = "cell-calibration.toml"'
echo "== daemon scan with the true hand-eye ([sensor.T_flange_camera])"
scan true '[sensor.T_flange_camera]
xyz_mm = [0.0, 45.0, 110.0]
q_wxyz = [0.7071067811865476, 0.0, 0.0, -0.7071067811865476]'

status=0
python3 - "$work" <<'EOF' || status=$?
import json, os, sys
work = sys.argv[1]
calib = json.load(open(os.path.join(work, "calib.json")))["runs"][0]
print(f"calibration: {calib['samples']} samples, refined hand-eye vs truth "
      f"{calib['phase2_refined']['hand_eye_dt_mm']:.3f} mm, "
      f"{calib['phase2_refined']['hand_eye_dq_deg']:.4f} deg")
res = {}
for name in ("written", "true"):
    d = os.path.join(work, name)
    daemon = json.load(open(os.path.join(d, "reports", "scan-1", "report.json")))
    dev = json.load(open(os.path.join(d, "report", "report.json"))).get("deviation") or {}
    res[name] = (daemon["sets_fused"], dev.get("voxels", 0), dev.get("mean_deg", 1e9),
                 dev.get("median_deg", 1e9), dev.get("p95_deg", 1e9))
    print(f"{name:8s} hand-eye: sets fused {res[name][0]:3d}, voxels {res[name][1]:6d}, azimuth error "
          f"mean {res[name][2]:.3f} median {res[name][3]:.3f} p95 {res[name][4]:.3f} deg")
ok = True
for name, (sets, voxels, mean, median, p95) in res.items():
    if sets < 3 or voxels < 1000:
        print(f"FAIL: {name}: too little fused ({sets} sets, {voxels} voxels)"); ok = False
    if mean > 3.0:
        print(f"FAIL: {name}: mean azimuth error {mean:.2f} deg > 3 deg"); ok = False
w, t = res["written"], res["true"]
if w[3] > t[3] + 0.5 or w[2] > t[2] + 0.75:
    print(f"FAIL: the written calibration scans worse than the true one (median {w[3]:.3f} vs "
          f"{t[3]:.3f} deg, bound +0.5; mean {w[2]:.3f} vs {t[2]:.3f} deg, bound +0.75)"); ok = False
print("PASS" if ok else "FAIL")
sys.exit(0 if ok else 1)
EOF
[ $status -eq 0 ] && [ -z "${CFRP_KEEP_WORK:-}" ] && rm -rf "$work"
exit $status
