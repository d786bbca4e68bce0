# Shared helpers for the whole-program tests (POSIX sh). Source with: . tests/cli/lib.sh
# Every check prints exactly one TAP line, "ok - NAME" or "not ok - NAME", plus optional
# "# ..." diagnostics. PEARLRIG names the binary (tests/run.sh sets it).

PEARLRIG=${PEARLRIG:-build/pearlrig}
case "$PEARLRIG" in
/*) ;;
*) PEARLRIG=$(pwd)/$PEARLRIG ;;
esac

tmp=$(mktemp -d) || exit 1
trap 'rm -rf "$tmp"' EXIT
trap 'exit 130' INT
trap 'exit 143' TERM
# Nothing here may touch the user's cache.
PEARLRIG_CACHE_DIR=$tmp/cache
export PEARLRIG_CACHE_DIR

tests_failed=0
status=0

# Print "# line" for every line of a file (at most 20), for diagnostics.
diag_file() { # FILE
	[ -s "$1" ] || return 0
	head -n 20 "$1" | sed 's/^/# /'
}

pass() { # NAME
	echo "ok - $1"
}

fail() { # NAME [DIAGNOSTIC...]
	echo "not ok - $1"
	tests_failed=$((tests_failed + 1))
	shift
	for d in "$@"; do
		echo "# $d"
	done
}

# Report a check from a shell condition: result NAME STATUS [DIAGNOSTIC...].
result() {
	_name=$1
	_rc=$2
	shift 2
	if [ "$_rc" -eq 0 ]; then
		pass "$_name"
	else
		fail "$_name" "$@"
	fi
}

skip() { # NAME REASON
	echo "ok - $1 # SKIP $2"
}

# Run a command with stdout in $tmp/out and stderr in $tmp/err; exit status in $status.
run() {
	"$@" > "$tmp/out" 2> "$tmp/err"
	status=$?
}

# Run pearlrig with the given arguments (same capture as run).
pr() {
	run "$PEARLRIG" "$@"
}

# check NAME CMD...: ok when CMD exits 0.
check() {
	_name=$1
	shift
	if "$@" > "$tmp/check.out" 2>&1; then
		pass "$_name"
	else
		fail "$_name" "command failed: $*"
		diag_file "$tmp/check.out"
	fi
}

# expect_status N NAME CMD...: ok when CMD exits with status N (output in $tmp/out, err).
expect_status() {
	_want=$1
	_name=$2
	shift 2
	run "$@"
	if [ "$status" -eq "$_want" ]; then
		pass "$_name"
	else
		fail "$_name" "expected exit $_want, got $status: $*"
		diag_file "$tmp/err"
	fi
}

# expect_error N TEXT NAME ARGS...: pearlrig ARGS exits N, its stderr contains TEXT (a fixed
# string) and it prints nothing on stdout.
expect_error() {
	_want=$1
	_text=$2
	_name=$3
	shift 3
	pr "$@"
	if [ "$status" -ne "$_want" ]; then
		fail "$_name" "expected exit $_want, got $status: pearlrig $*"
		diag_file "$tmp/err"
	elif ! grep -qF -- "$_text" "$tmp/err"; then
		fail "$_name" "stderr does not contain '$_text': pearlrig $*"
		diag_file "$tmp/err"
	elif [ -s "$tmp/out" ]; then
		fail "$_name" "printed on stdout as well: pearlrig $*"
		diag_file "$tmp/out"
	else
		pass "$_name"
	fi
}

# Numeric comparisons (awk): |A - B| <= TOL.
approx() { # A B TOL
	awk -v a="$1" -v b="$2" -v t="$3" 'BEGIN {
		d = a - b; if (d < 0) d = -d
		exit !(a == a + 0 && b == b + 0 && d <= t)
	}'
}

# check_approx NAME GOT WANT TOL
check_approx() {
	if approx "$2" "$3" "$4"; then
		pass "$1"
	else
		fail "$1" "got $2, expected $3 within $4"
	fi
}

# Write a file from the remaining arguments, one argument a line.
write_lines() { # FILE LINE...
	_f=$1
	shift
	: > "$_f"
	for _l in "$@"; do
		printf '%s\n' "$_l" >> "$_f"
	done
}

# python3 for JSON checks: the real interpreter (sys.executable), not a slow wrapper such as a
# pyenv shim; empty when there is none. Use as "$PYTHON".
PYTHON=
if command -v python3 > /dev/null 2>&1; then
	PYTHON=$(python3 -c 'import json, sys; print(sys.executable)' 2> /dev/null)
	[ -n "$PYTHON" ] && [ -x "$PYTHON" ] || PYTHON=
fi

have_python() {
	[ -n "$PYTHON" ]
}

# The first N bytes of FILE as lower-case hex pairs separated by single spaces ("89 50 4e").
magic_bytes() { # FILE N
	od -An -tx1 -N"$2" "$1" 2> /dev/null | tr -s ' \n' '  ' | sed 's/^ *//; s/ *$//'
}

# "W H" of a PNG from its IHDR chunk (bytes 17-24, big-endian); empty when FILE is no PNG.
png_size() { # FILE
	[ "$(magic_bytes "$1" 8)" = "89 50 4e 47 0d 0a 1a 0a" ] || return 1
	od -An -tu1 -j16 -N8 "$1" | awk '{ n = 0; for (i = 1; i <= NF; i++) v[n++] = $i }
		END { if (n != 8) exit 1
			print v[0] * 16777216 + v[1] * 65536 + v[2] * 256 + v[3],
			      v[4] * 16777216 + v[5] * 65536 + v[6] * 256 + v[7] }'
}

# "W H" of a JPEG from its frame header (SOF0..SOF2), walking the marker segments from SOI;
# empty, and status 1, when FILE is no JPEG (no SOI, no frame header, or no EOI at its end).
jpeg_size() { # FILE
	[ "$(magic_bytes "$1" 3)" = "ff d8 ff" ] || return 1
	[ "$(od -An -tx1 -j"$(($(file_bytes "$1") - 2))" "$1" | tr -d ' \n')" = "ffd9" ] || return 1
	od -An -tu1 -v "$1" | awk '{ for (i = 1; i <= NF; i++) b[n++] = $i }
		END { at = 2
			while (at + 8 < n && b[at] == 255) {
				m = b[at + 1]
				if (m >= 192 && m <= 194) {
					print b[at + 7] * 256 + b[at + 8], b[at + 5] * 256 + b[at + 6]
					exit 0
				}
				at += 2 + b[at + 2] * 256 + b[at + 3]
			}
			exit 1 }'
}

# The size of FILE in bytes.
file_bytes() { # FILE
	wc -c < "$1" | tr -d ' '
}

# End of a test file: exit status 1 when any check failed.
finish() {
	[ "$tests_failed" -eq 0 ]
	exit $?
}
