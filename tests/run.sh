#!/bin/sh
# Run every test: cmocka unit tests (TAP output) and whole-program tests in tests/cli.
# Usage: tests/run.sh BUILD_DIR. Ends with one line "N passed, N failed".
build=${1:-build}
passed=0
failed=0
failures=""
log=$(mktemp)
trap 'rm -f "$log"' EXIT

count() { # $1 = suite name; TAP lines in $log; $2 = exit status
	p=$(grep -c '^ok ' "$log")
	f=$(grep -c '^not ok ' "$log")
	if [ "$2" -ne 0 ] && [ "$f" -eq 0 ]; then
		f=1 # crashed or sanitizer abort without a TAP failure line
		echo "not ok - $1 exited with status $2" >> "$log"
	fi
	passed=$((passed + p))
	failed=$((failed + f))
	if [ "$f" -ne 0 ]; then
		failures="$failures $1"
		grep -v '^ok ' "$log" >&2
	fi
	echo "$1: $p passed, $f failed" >&2
}

for t in "$build"/tests/test_*; do
	case "$t" in *.o|*.d) continue ;; esac
	[ -x "$t" ] || continue
	CMOCKA_MESSAGE_OUTPUT=TAP "$t" > "$log" 2>&1
	count "$(basename "$t")" $?
done

for t in tests/cli/test_*.sh; do
	[ -f "$t" ] || continue
	PEARLRIG="$build/pearlrig" sh "$t" > "$log" 2>&1
	count "cli/$(basename "$t" .sh)" $?
done

[ -n "$failures" ] && echo "failed suites:$failures" >&2
echo "$passed passed, $failed failed"
[ "$failed" -eq 0 ]
