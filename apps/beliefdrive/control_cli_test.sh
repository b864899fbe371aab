#!/usr/bin/env bash
# End-to-end checks of `beliefdrive bench control` and `beliefdrive drive`: the JSON contract on
# small runs of both dynamics, a short closed-loop run and its report, and controller and scenario
# files with a bad field rejected with a non-zero exit naming the field.
# Usage: control_cli_test.sh BELIEFDRIVE_BINARY WORK_DIR SOURCE_DIR
set -euo pipefail
BIN=$1
WORK=$2
SRC=$3
rm -rf "$WORK" && mkdir -p "$WORK" && cd "$WORK"
PY=/usr/bin/python3
failures=0
fail() { echo "FAIL: $*"; failures=$((failures + 1)); }

check_json() {  # file samples horizon dynamics
  $PY - "$@" <<'PYEOF'
import json, sys
path, samples, horizon, dynamics = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
d = json.load(open(path))
for key in ["samples", "horizon", "median_iteration_ms", "p99_iteration_ms", "sample_steps_per_s", "sampling_ms",
            "rollout_ms", "cost_ms", "update_ms", "peak_gflops", "seed", "dynamics"]:
    assert key in d, key
assert d["samples"] == samples and d["horizon"] == horizon and d["dynamics"] == dynamics, d
assert 0 < d["median_iteration_ms"] <= d["p99_iteration_ms"], d
assert d["sample_steps_per_s"] > 0 and d["peak_gflops"] > 0, d
assert d["safe_stops"] == 0, d
PYEOF
}

"$BIN" bench control --samples 64 --horizon 40 --iterations 2 --threads 1 --json > belief.json || fail "bench control --json"
check_json belief.json 64 40 belief || fail "belief JSON fields"
"$BIN" bench control --dynamics bicycle --samples 128 --horizon 50 --iterations 2 --json > bicycle.json \
  || fail "bench control --dynamics bicycle"
check_json bicycle.json 128 50 bicycle || fail "bicycle JSON fields"
"$BIN" bench control --controller "$SRC/configs/controllers/default.yaml" --samples 32 --horizon 20 --iterations 1 \
  > text.txt || fail "shipped controller"
grep -q "median" text.txt || fail "text report"

# Bad controller files: each exits non-zero and names the field.
printf 'mppi:\n  lambda: -2.0\n' > negative_lambda.yaml
printf 'cost:\n  risk:\n    measure: cvarr\n' > unknown_risk.yaml
printf 'sampling:\n  std_dev: [0.1, 0.2]\n' > short_std.yaml
printf 'mppi:\n  lamda: 2.0\n' > misspelt.yaml
for case in "negative_lambda.yaml:mppi.lambda" "unknown_risk.yaml:cost.risk.measure" "short_std.yaml:std_dev" \
            "misspelt.yaml:lamda"; do
  file=${case%%:*}
  field=${case#*:}
  set +e; "$BIN" bench control --controller "$file" --samples 8 --horizon 5 --iterations 1 2> err.txt > /dev/null; rc=$?; set -e
  [ "$rc" -ne 0 ] || fail "$file accepted"
  grep -q "$field" err.txt || fail "$file: message does not name $field: $(cat err.txt)"
  grep -q "$file" err.txt || fail "$file: message does not name the file: $(cat err.txt)"
done
set +e; "$BIN" bench control --dynamics tank --samples 8 --horizon 5 2> err.txt > /dev/null; rc=$?; set -e
[ "$rc" -ne 0 ] || fail "unknown --dynamics accepted"
grep -q "tank" err.txt || fail "unknown --dynamics not named"

# drive: a short scenario with a small controller writes the report; bad scenarios are named.
sed -e 's/samples: 2048/samples: 128/' -e 's/horizon: 250 /horizon: 100 /' "$SRC/configs/controllers/default.yaml" > small.yaml
grep -q "samples: 128" small.yaml || fail "small controller"
sed -e 's/\[60.0, 0.0\]/[15.0, 0.0]/' -e 's/time_limit_s: 40.0/time_limit_s: 15.0/' "$SRC/configs/scenarios/short.yaml" > near.yaml
"$BIN" drive --scenario near.yaml --controller small.yaml --out run > drive.txt 2>&1 || fail "drive: $(cat drive.txt)"
$PY - run/summary.json run/log.csv <<'PYEOF' || fail "drive report"
import json, sys
d = json.load(open(sys.argv[1]))
for key in ["goal_reached", "collisions", "rollovers", "distance_m", "duration_s", "mean_speed_mps", "median_speed_mps",
            "limiter_fraction", "max_abs_vy_mps", "max_roll_rad", "max_pitch_rad", "mean_iteration_ms", "seed"]:
    assert key in d, key
assert d["goal_reached"] and d["collisions"] == 0 and d["distance_m"] > 10, d
header = open(sys.argv[2]).readline().strip().split(",")
assert header[:4] == ["t", "p_x", "p_y", "p_z"] and "true_v_x" in header, header[:8]
PYEOF
printf 'waypoints: [[10, 0]]\nacceptance_m: -1\n' > bad_scenario.yaml
set +e; "$BIN" drive --scenario bad_scenario.yaml --out bad_run 2> err.txt > /dev/null; rc=$?; set -e
[ "$rc" -ne 0 ] || fail "bad scenario accepted"
grep -q "acceptance_m" err.txt || fail "bad scenario field not named: $(cat err.txt)"
grep -q "bad_scenario.yaml" err.txt || fail "bad scenario file not named: $(cat err.txt)"

if [ "$failures" -ne 0 ]; then
  echo "control_cli_test: $failures failure(s)"
  exit 1
fi
echo "control_cli_test: all checks passed"
