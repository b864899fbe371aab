#!/usr/bin/env bash
# End-to-end checks of `beliefdrive world generate|info`: byte-identical output for a seed,
# validation of a saved world, corrupt input, usage errors. Usage: world_cli_test.sh BINARY WORK_DIR
set -euo pipefail
BIN=$1
WORK=$2
rm -rf "$WORK" && mkdir -p "$WORK" && cd "$WORK"
failures=0
fail() { echo "FAIL: $*"; failures=$((failures + 1)); }

# Same seed twice: identical files, PNG included.
"$BIN" world generate --seed 7 --type ranch --out W1 > gen1.txt || fail "generate W1"
"$BIN" world generate --seed 7 --type ranch --out W2 > gen2.txt || fail "generate W2"
for f in map.bdmap world.yaml preview.png; do
  [ -s "W1/$f" ] || fail "W1/$f missing or empty"
  cmp -s "W1/$f" "W2/$f" || fail "W1/$f and W2/$f differ"
done
[ "$(ls W1 | sort | tr '\n' ' ')" = "map.bdmap preview.png world.yaml " ] || fail "unexpected files in W1: $(ls W1)"
grep -q "ranch (seed 7)" gen1.txt || fail "generate summary lacks the type and seed: $(cat gen1.txt)"
grep -q "800 x 800 cells" gen1.txt || fail "default world is not 800 x 800 cells"
grep -Eq "[0-9]+ trees, [0-9]+ bushes, [0-9]+ ditches" gen1.txt || fail "generate summary lacks object counts"
[ "$(head -c 8 W1/preview.png | od -An -tx1 | tr -d ' \n')" = "89504e470d0a1a0a" ] || fail "preview.png is not a PNG"

# A different seed gives a different world.
"$BIN" world generate --seed 8 --type ranch --size 60 --resolution 0.5 --out W3 > /dev/null || fail "generate W3"
"$BIN" world generate --seed 9 --type ranch --size 60 --resolution 0.5 --out W4 > /dev/null || fail "generate W4"
! cmp -s W3/map.bdmap W4/map.bdmap || fail "seeds 8 and 9 gave identical maps"

# info validates and prints the same summary as generate.
"$BIN" world info W1 > info.txt || fail "world info W1"
grep -q "valid world" info.txt || fail "world info did not report a valid world"
diff <(grep -v "^wrote" gen1.txt) <(grep -v "valid world" info.txt) > /dev/null || fail "info summary differs from generate's"

# Corrupt worlds: exit 1, message names the file, no crash.
expect_bad() {  # dir file-named description
  set +e
  "$BIN" world info "$1" > /dev/null 2> err.txt
  local rc=$?
  set -e
  [ "$rc" -eq 1 ] || fail "$3: exit code $rc (want 1)"
  grep -q "$2" err.txt || fail "$3: message does not name $2: $(cat err.txt)"
}
cp -r W3 T && head -c 10000 W3/map.bdmap > T/map.bdmap
expect_bad T "T/map.bdmap" "truncated map"
rm -rf T && cp -r W3 T && printf 'format_version: 1\ntype: [\n' > T/world.yaml
expect_bad T "T/world.yaml" "malformed yaml"
rm -rf T && cp -r W3 T && sed -i 's/^seed: 8$/seed: 8\nextra: 1/' T/world.yaml
expect_bad T "T/world.yaml" "unknown field"
rm -rf T && cp -r W3 T && rm T/map.bdmap
expect_bad T "T/map.bdmap" "missing map"
expect_bad nowhere "nowhere" "missing directory"
rm -rf T && cp -r W3 T && rm T/preview.png
"$BIN" world info T > /dev/null || fail "a world without preview.png must load"

# Usage errors: exit 2.
usage() {  # description args...
  local what=$1
  shift
  set +e
  "$BIN" "$@" > /dev/null 2> err.txt
  local rc=$?
  set -e
  [ "$rc" -eq 2 ] || fail "$what: exit code $rc (want 2): $(cat err.txt)"
}
usage "--type moon" world generate --seed 1 --type moon --out M
grep -q "moon" err.txt || fail "--type moon: value not named: $(cat err.txt)"
[ ! -e M ] || fail "--type moon wrote output"
usage "missing --out" world generate --seed 1 --type desert
usage "size not a multiple of resolution" world generate --seed 1 --type desert --size 100 --resolution 0.3 --out M
usage "negative size" world generate --seed 1 --type desert --size -5 --out M
usage "world without subcommand" world
usage "info without dir" world info

if [ "$failures" -ne 0 ]; then
  echo "world_cli_test: $failures failure(s)"
  exit 1
fi
echo "world_cli_test: all checks passed"
