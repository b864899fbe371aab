#!/usr/bin/env bash
# End-to-end checks of `beliefdrive train | eval`: a tiny simulated dataset, a short training run,
# the report's files and keys, a log without a required channel, a corrupt model file, and a
# user log through a column mapping without RPM. Usage: learn_cli_test.sh BINARY WORK_DIR SOURCE_DIR
set -euo pipefail
BIN=$1
WORK=$2
SRC=$3
rm -rf "$WORK" && mkdir -p "$WORK" && cd "$WORK"
failures=0
fail() { echo "FAIL: $*"; failures=$((failures + 1)); }

"$BIN" generate --worlds 1 --minutes 0.6 --seed 3 --size 80 --out data > /dev/null || fail "generate"
# Train the parametric preset briefly on 1 s horizons (seconds, not minutes, under sanitizers).
"$BIN" train --data data --model "$SRC/configs/models/parametric.yaml" --out m/param.bdm --epochs 1 \
  --horizon 1 --stride 1 --batch 8 --max-trajectories 8 --val-fraction 0.3 > train.txt 2> train.err ||
  fail "train: $(cat train.err)"
[ -s m/param.bdm ] || fail "no model file"
head -1 m/param.bdm | grep -q "^beliefdrive-model " || fail "model file lacks its magic line"
grep -q "best epoch" m/param.bdm.train.txt || fail "training record lacks the epochs"

# Two models side by side (the same file twice gets distinct report names).
"$BIN" eval --model m/param.bdm --model m/param.bdm --data data --out report --horizon 1 --stride 1 \
  --max-trajectories 6 --no-plots > eval.txt 2> eval.err || fail "eval: $(cat eval.err)"
for key in median_nll mean_nll p75_nll coverage_68 coverage_95 median_final_distance_error_m; do
  grep -q "\"$key\"" report/summary.json || fail "summary.json lacks $key"
done
grep -q '"models": \["parametric", "parametric_2"\]' report/summary.json || fail "summary.json lacks the model list"
[ "$(wc -l < report/parametric/trajectories.csv)" -eq 7 ] || fail "trajectories.csv should have 6 rows + header"
cov=$(grep -m1 '"coverage_95"' report/summary.json | sed 's/.*: \([0-9.e-]*\),/\1/')
awk -v c="$cov" 'BEGIN { exit !(c >= 0 && c <= 1) }' || fail "coverage_95 = $cov is not a fraction"

expect_fail() {  # description pattern command...
  local what=$1 pattern=$2
  shift 2
  set +e
  "$@" > /dev/null 2> err.txt
  local rc=$?
  set -e
  [ "$rc" -eq 1 ] || fail "$what: exit code $rc (want 1): $(cat err.txt)"
  grep -q -- "$pattern" err.txt || fail "$what: message lacks '$pattern': $(cat err.txt)"
}

# Train calibrated the coverage by default; calibrate does it again on a model file, and the
# written file loads (eval) with the calibration recorded.
grep -q "^coverage_calibration_offset: " m/param.bdm || fail "train did not record its coverage calibration"
"$BIN" calibrate --model m/param.bdm --data data --out m/param_cal.bdm --horizon 1 --stride 1 --val-fraction 0.3 \
  --target 0.9 > cal.txt 2> cal.err || fail "calibrate: $(cat cal.err)"
grep -q "coverage_95 .* -> " cal.txt || fail "calibrate did not report the coverage: $(cat cal.txt)"
[ "$(grep -c "^coverage_calibration_target: " m/param_cal.bdm)" -eq 2 ] || fail "calibrate did not append to the provenance"
"$BIN" eval --model m/param_cal.bdm --data data --out report_cal --horizon 1 --stride 1 --no-plots > /dev/null 2> ecal.err ||
  fail "eval of the calibrated model: $(cat ecal.err)"
expect_fail "calibrate with a target of 1" "target" "$BIN" calibrate --model m/param.bdm --data data --out m/x.bdm --target 1
# --held-out calibrates on every episode of the given logs (other worlds): more trajectories than
# the validation split's, and the provenance says which set it was.
"$BIN" generate --worlds 1 --minutes 0.4 --seed 4 --size 80 --out heldout > /dev/null || fail "generate held-out"
"$BIN" calibrate --model m/param.bdm --data heldout --held-out --out m/param_ho.bdm --horizon 1 --stride 1 \
  --max-trajectories 0 --target 0.9 > ho.txt 2> ho.err || fail "calibrate --held-out: $(cat ho.err)"
grep -q "^coverage_calibration_set: held-out logs" m/param_ho.bdm || fail "held-out calibration not in the provenance"
grep -q "^coverage_calibration_set: validation split" m/param_cal.bdm || fail "split calibration not in the provenance"
n_ho=$(sed -n 's/.*: \([0-9]*\) held-out trajectories from \([0-9]*\) logs.*/\1 \2/p' ho.txt)
n_val=$(sed -n 's/.*: \([0-9]*\) validation trajectories from \([0-9]*\) logs.*/\1 \2/p' cal.txt)
[ -n "$n_ho" ] && [ -n "$n_val" ] || fail "calibrate did not report its trajectories: $(cat ho.txt) / $(cat cal.txt)"
n_logs=$(ls heldout/episode_*.csv | wc -l)
[ "${n_ho#* }" -eq "$n_logs" ] || fail "--held-out used ${n_ho#* } of $n_logs logs"

# A log without the v_y column: eval fails and names the channel.
mkdir -p nov_y
log=$(ls data/*.csv | head -1)
col=$(head -2 "$log" | tail -1 | tr ',' '\n' | grep -n '^v_y$' | cut -d: -f1)
cut -d, -f"$col" --complement "$log" > nov_y/episode.csv
expect_fail "log without v_y" "v_y" "$BIN" eval --model m/param.bdm --data nov_y --out r2 --horizon 1 --no-plots

# A corrupt model file: named in the message.
sed '3s/./X/' m/param.bdm > m/corrupt.bdm
expect_fail "corrupt model" "corrupt.bdm" "$BIN" eval --model m/corrupt.bdm --data data --out r3 --horizon 1 --no-plots

# A user's log through a column mapping: 25 Hz, no RPM, brake pedal, other names and units.
awk -F, -v OFS=, 'NR == 1 { next }
  NR == 2 { print "time_ms,x_m,y_m,heading_deg,speed_kph,lat_speed_mps,yaw_rate_dps,steer_wheel_deg,steer_rate_dps,brake_pedal_pct,throttle_pct,brake_cmd_pct,steer_cmd"; next }
  (NR % 2) == 1 { print $1 * 1000, $2, $3, $5 * 57.29577951308232, $8 * 3.6, $9, $11 * 57.29577951308232, $14, 0, $15 / 100, $17 * 100, $18 * 100, $19 }' \
  "$log" > user.csv
cat > user_mapping.yaml <<'YAML'
format: beliefdrive_column_mapping
version: 1
name: test-car
time: {column: time_ms, unit: ms}
channels:
  p_x: {column: x_m, unit: m}
  p_y: {column: y_m, unit: m}
  yaw: {column: heading_deg, unit: deg, unwrap: true}
  v_x: {column: speed_kph, unit: km/h}
  v_y: {column: lat_speed_mps, unit: m/s}
  yaw_rate: {column: yaw_rate_dps, unit: deg/s}
  steer: {column: steer_wheel_deg, unit: deg}
  steer_rate: {derive: derivative, of: steer}
  brake: {column: brake_pedal_pct, unit: percent}
  rpm: {absent: true}
  throttle: {column: throttle_pct, unit: percent}
  brake_cmd: {column: brake_cmd_pct, unit: percent}
  steer_cmd: {column: steer_cmd}
  p_z: {absent: true, default: 0}
  roll: {absent: true, default: 0}
  pitch: {absent: true, default: 0}
  v_z: {absent: true, default: 0}
  roll_rate: {absent: true, default: 0}
  pitch_rate: {absent: true, default: 0}
  eta_x: {absent: true, default: 0}
  eta_y: {absent: true, default: 0}
  eta_z: {absent: true, default: 1}
YAML
# The constant-velocity preset does not read RPM: it trains and evaluates on the mapped log.
"$BIN" train --data user.csv --mapping user_mapping.yaml --model "$SRC/configs/models/constant_velocity.yaml" \
  --out m/cv.bdm --epochs 1 --horizon 1 --stride 1 --batch 4 --max-trajectories 4 --val-fraction 0 > /dev/null 2> cv.err ||
  fail "train through the mapping: $(cat cv.err)"
# The vehicle model on a log without RPM: the engine delay model is switched off (engine: none),
# and the trained model evaluates on such logs.
"$BIN" train --data user.csv --mapping user_mapping.yaml --model "$SRC/configs/models/parametric.yaml" \
  --out m/user.bdm --epochs 1 --horizon 1 --stride 1 --batch 4 --max-trajectories 4 --val-fraction 0 \
  --delay-epochs 1 > /dev/null 2> user.err || fail "train the vehicle model without rpm: $(cat user.err)"
grep -q "delay.engine set to none" user.err || fail "train did not say that the engine model is off: $(cat user.err)"
grep -q "engine: none" m/user.bdm || fail "the model file's config lacks engine: none"
"$BIN" eval --model m/user.bdm --data user.csv --mapping user_mapping.yaml --out r4 --horizon 1 --no-plots \
  > /dev/null 2> e4.err || fail "eval through the mapping: $(cat e4.err)"
# An absent channel has no error to report; the distance error is reported once.
grep -q '"median_final_rpm_error": null' r4/summary.json || fail "the rpm error of a log without rpm is not null"
[ "$(grep -c 'final_distance' r4/summary.json)" -eq 2 ] || fail "summary.json should hold the median and mean distance error once each"
# The same log with its header as a comment line (numpy.savetxt): read, and the same model results.
sed '1s/^/# /' user.csv > user_np.csv
"$BIN" eval --model m/user.bdm --data user_np.csv --mapping user_mapping.yaml --out r6 --horizon 1 --no-plots \
  > /dev/null 2> e6.err || fail "eval of a log with a commented header: $(cat e6.err)"
[ "$(grep median_nll r6/summary.json)" = "$(grep median_nll r4/summary.json)" ] ||
  fail "the commented-header log gives other results: $(grep median_nll r4/summary.json r6/summary.json)"
# A model that reads rpm, on a log without it: the error names the channel.
expect_fail "rpm-reading model on a log without rpm" "rpm" "$BIN" eval --model m/param.bdm --data user.csv \
  --mapping user_mapping.yaml --out r5 --horizon 1 --no-plots

# Data-parallel training: two ranks on localhost give the model of one process with the same
# global batch (Gloo over TCP); rank 0 alone writes it.
port=0
for p in $(seq $((20000 + $$ % 20000)) $((20050 + $$ % 20000))); do
  if ! (echo > "/dev/tcp/127.0.0.1/$p") 2> /dev/null; then port=$p; break; fi
done
# float64, one minibatch per pass (the presets train grouped in float32).
common=(--data data --model "$SRC/configs/models/parametric.yaml" --epochs 1 --horizon 1 --stride 1 --batch 4
        --max-trajectories 8 --val-fraction 0.3 --delay-epochs 1 --threads 1 --float64 --groups 1)
"$BIN" train "${common[@]}" --out m/one.bdm > /dev/null 2> one.err || fail "train (1 process): $(cat one.err)"
"$BIN" train "${common[@]}" --out m/ddp.bdm --world-size 2 --rank 1 --master "127.0.0.1:$port" > rank1.txt 2> rank1.err &
rank1=$!
"$BIN" train "${common[@]}" --out m/ddp.bdm --world-size 2 --rank 0 --master "127.0.0.1:$port" > /dev/null 2> rank0.err ||
  fail "train rank 0: $(cat rank0.err)"
wait "$rank1" || fail "train rank 1: $(cat rank1.err)"
grep -q "rank 1 of 2 done" rank1.txt || fail "rank 1 did not report: $(cat rank1.txt)"
# Every trained number (fit constants and arrays) agrees to 1e-6 relative (float64; only the
# summation order of the gradients differs).
numbers() { sed -n -e '/^params /,/^provenance /p' -e '/^arrays /,/^checksum /p' "$1" | grep -v '^params \|^provenance \|^checksum ' |
  tr ' :' '\n\n' | grep -E '^-?[0-9.]+(e[-+]?[0-9]+)?$'; }
numbers m/one.bdm > one.num
numbers m/ddp.bdm > ddp.num
[ "$(wc -l < one.num)" -gt 100 ] || fail "too few numbers read from the model file ($(wc -l < one.num))"
paste one.num ddp.num | awk '{ d = $1 - $2; if (d < 0) d = -d; s = ($1 < 0 ? -$1 : $1); if (d > 1e-6 * s + 1e-12) { print; bad++ } }
  END { exit bad > 0 }' > differ.txt || fail "2 ranks and 1 process train different parameters: $(head -3 differ.txt)"
[ "$(wc -l < one.num)" -eq "$(wc -l < ddp.num)" ] || fail "the two model files hold different numbers of values"
"$BIN" eval --model m/one.bdm --model m/ddp.bdm --data data --out r7 --horizon 1 --stride 1 --max-trajectories 6 \
  --no-plots > /dev/null 2> e7.err || fail "eval of the distributed model: $(cat e7.err)"
a=$(grep -m1 '"median_nll"' r7/summary.json | sed 's/.*: \([-0-9.e]*\),/\1/')
b=$(grep '"median_nll"' r7/summary.json | tail -1 | sed 's/.*: \([-0-9.e]*\),/\1/')
awk -v a="$a" -v b="$b" 'BEGIN { d = a - b; if (d < 0) d = -d; s = (a < 0 ? -a : a); exit !(d <= 1e-6 * s + 1e-9) }' ||
  fail "2 ranks and 1 process differ: median NLL $a vs $b"
# Grouped minibatches end to end: the file loads; with worker threads an explicit --groups is an error.
grouped=(--data data --model "$SRC/configs/models/parametric.yaml" --epochs 1 --horizon 1 --stride 1 --batch 2
         --max-trajectories 8 --val-fraction 0.3 --delay-epochs 1 --threads 1 --groups 2 --float64)
"$BIN" train "${grouped[@]}" --out m/grouped.bdm > /dev/null 2> grouped.err || fail "train --groups 2: $(cat grouped.err)"
grep -q -- "--groups 2" m/grouped.bdm || fail "the grouped model's provenance lacks --groups 2"
"$BIN" eval --model m/grouped.bdm --data data --out r8 --horizon 1 --stride 1 --max-trajectories 4 --no-plots \
  > /dev/null 2> e8.err || fail "eval of the grouped model: $(cat e8.err)"
expect_fail "groups with worker threads" "training.groups" "$BIN" train "${grouped[@]}" --workers 2 --out m/bad.bdm
# Two ranks group their shares of each minibatch: the model of one grouped process.
port2=0
for p in $(seq $((port + 1)) $((port + 50))); do
  if ! (echo > "/dev/tcp/127.0.0.1/$p") 2> /dev/null; then port2=$p; break; fi
done
"$BIN" train "${grouped[@]}" --out m/gddp.bdm --world-size 2 --rank 1 --master "127.0.0.1:$port2" > grank1.txt 2> grank1.err &
grank1=$!
"$BIN" train "${grouped[@]}" --out m/gddp.bdm --world-size 2 --rank 0 --master "127.0.0.1:$port2" > /dev/null 2> grank0.err ||
  fail "grouped train rank 0: $(cat grank0.err)"
wait "$grank1" || fail "grouped train rank 1: $(cat grank1.err)"
numbers m/grouped.bdm > gone.num
numbers m/gddp.bdm > gddp.num
[ "$(wc -l < gone.num)" -gt 100 ] && [ "$(wc -l < gone.num)" -eq "$(wc -l < gddp.num)" ] ||
  fail "the grouped model files hold $(wc -l < gone.num) and $(wc -l < gddp.num) numbers"
paste gone.num gddp.num | awk '{ d = $1 - $2; if (d < 0) d = -d; s = ($1 < 0 ? -$1 : $1); if (d > 1e-6 * s + 1e-12) { print; bad++ } }
  END { exit bad > 0 }' > gdiffer.txt || fail "2 grouped ranks and 1 grouped process differ: $(head -3 gdiffer.txt)"
expect_fail "float32 and float64 at once" "--float32 and --float64" "$BIN" train "${common[@]}" --float32 --out m/bad.bdm
expect_fail "a rank outside the world" "--rank must lie in 0..1" "$BIN" train "${common[@]}" --out m/bad.bdm \
  --world-size 2 --rank 2

if [ "$failures" -ne 0 ]; then
  echo "$failures failure(s)"
  exit 1
fi
echo "learn CLI checks passed"
