#!/usr/bin/env bash
# End-to-end checks of the beliefdrive CLI: exit codes, rollout physics from the outside, and
# bad-input handling. Usage: cli_test.sh BELIEFDRIVE_BINARY WORK_DIR
set -euo pipefail
BIN=$1
WORK=$2
rm -rf "$WORK" && mkdir -p "$WORK" && cd "$WORK"
PY=/usr/bin/python3
failures=0
fail() { echo "FAIL: $*"; failures=$((failures + 1)); }

# --version and usage errors.
"$BIN" --version | grep -Eq '^beliefdrive [0-9]+\.[0-9]+\.[0-9]+$' || fail "--version"
set +e
"$BIN" --bogus 2> err.txt; rc=$?
set -e
[ "$rc" -eq 2 ] || fail "--bogus exit code $rc (want 2)"
grep -q -- "--bogus" err.txt || fail "--bogus not named on stderr"
set +e; "$BIN" vehicle frobnicate 2> /dev/null; rc=$?; set -e
[ "$rc" -eq 2 ] || fail "unknown subcommand exit code $rc (want 2)"

# Controls files: t from 0 to T at 50 Hz with constant throttle/brake/steering.
make_controls() {  # file seconds throttle brake steering
  $PY - "$@" <<'PYEOF'
import sys
path, T, th, br, st = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]
with open(path, "w") as f:
    f.write("t,throttle,brake,steering\n")
    for k in range(int(round(T / 0.02)) + 1):
        f.write(f"{k * 0.02:.2f},{th},{br},{st}\n")
PYEOF
}
make_controls throttle.csv 3 1 0 0
make_controls brake.csv 5 0 1 0
make_controls steer.csv 40 0.3 0 0.3
make_controls noise.csv 5 0.5 0 0.2

"$BIN" vehicle rollout --controls throttle.csv --out throttle_out.csv > /dev/null || fail "rollout throttle"
"$BIN" vehicle rollout --controls brake.csv --out brake_out.csv --initial-speed 5 > /dev/null || fail "rollout brake"
"$BIN" vehicle rollout --controls steer.csv --out steer_out.csv --initial-speed 6 > /dev/null || fail "rollout steer"
"$BIN" vehicle params --out params.yaml || fail "vehicle params"
"$BIN" vehicle rollout --controls noise.csv --out noise_out.csv --initial-speed 4 --config params.yaml \
  --process-noise 0.02 0.02 0.002 0.1 > /dev/null || fail "rollout with config and noise"

$PY - <<'PYEOF' || failures=$((failures + 1))
import csv, math, sys
import numpy as np

def load(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}

ok = True
def check(cond, msg):
    global ok
    if not cond:
        print("FAIL:", msg)
        ok = False

required = ["t", "p_x", "p_y", "yaw", "v_x", "v_y", "yaw_rate"]
th = load("throttle_out.csv")
for c in required + ["cov_p_x_p_x", "cov_p_x_p_y", "cov_v_x_v_x"]:
    check(c in th, f"column {c} missing")
check(len(th["t"]) == 151, f"throttle rows {len(th['t'])}")
check(np.all(np.diff(th["v_x"]) > 0), "full throttle does not accelerate monotonically for 3 s")

br = load("brake_out.csv")
check(br["v_x"].min() >= -0.05, f"brake: v_x went to {br['v_x'].min()}")
check(abs(br["v_x"][-1]) < 0.05, f"brake: did not stop (v_x {br['v_x'][-1]})")

st = load("steer_out.csv")
# The model's own constants (vehicle/geometry.h), as `vehicle params` wrote them.
params = dict(l.split(":", 1) for l in open("params.yaml") if ":" in l and not l.startswith("#"))
steer_can_per_rad = float(params["steer_can_per_rad"])
wheel_base = float(params["wheel_base"])
tail = st["t"] > 30.0
r = st["yaw_rate"][tail]
check(np.ptp(r) < 0.02 * abs(r.mean()), f"yaw rate not steady: range {np.ptp(r)}")
check(np.all(r > 0), "positive steering must give positive yaw rate")
kin = st["v_x"][tail] * (st["steer"][tail] / steer_can_per_rad) / wheel_base
check(np.all(np.abs(r - kin) <= 0.25 * np.abs(kin)), "yaw rate not within 25% of kinematic")

no = load("noise_out.csv")
names = ["p_x", "p_y", "yaw", "v_x"]
check(len(no["t"]) >= 250, "noise rollout shorter than 250 steps")
for k in range(len(no["t"])):
    P = np.zeros((4, 4))
    for a in range(4):
        for b in range(a, 4):
            P[a, b] = P[b, a] = no[f"cov_{names[a]}_{names[b]}"][k]
    if np.linalg.eigvalsh(P).min() < -1e-12 * np.abs(P).max():
        check(False, f"covariance not PSD at step {k}")
        break
sys.exit(0 if ok else 1)
PYEOF

# Bad controls files: non-zero exit, file and row named, no output written.
printf 't,throttle,brake\n0,1,0\n0.02,1,0\n' > missing.csv
printf 't,throttle,brake,steering\n0,1,0,0\n0.02,nan,0,0\n' > nan.csv
printf 't,throttle,brake,steering\n0,1,0,0\n0.02,1,0,0\n0.02,1,0,0\n' > time.csv
for bad in missing nan time; do
  rm -f bad_out.csv
  set +e; "$BIN" vehicle rollout --controls $bad.csv --out bad_out.csv 2> err.txt; rc=$?; set -e
  [ "$rc" -ne 0 ] || fail "$bad.csv accepted"
  grep -q "$bad.csv" err.txt || fail "$bad.csv: message does not name the file: $(cat err.txt)"
  [ ! -e bad_out.csv ] || fail "$bad.csv: output written despite the error"
done
grep -q "steering" <("$BIN" vehicle rollout --controls missing.csv --out x.csv 2>&1 || true) || fail "missing column not named"
grep -q "row 3" <("$BIN" vehicle rollout --controls nan.csv --out x.csv 2>&1 || true) || fail "NaN row not named"
grep -q "row 4" <("$BIN" vehicle rollout --controls time.csv --out x.csv 2>&1 || true) || fail "time row not named"

# Demo runs and writes its files.
"$BIN" demo --quick --out demo > demo.txt || fail "demo"  # --quick: a small closed-loop controller (sanitizer build)
[ -s demo/rollout_open_loop.csv ] || fail "demo output"
grep -q "\"goal_reached\": true" demo/drive/summary.json || fail "demo closed loop: $(cat demo/drive/summary.json 2>&1)"

if [ "$failures" -ne 0 ]; then
  echo "cli_test: $failures failure(s)"
  exit 1
fi
echo "cli_test: all checks passed"
