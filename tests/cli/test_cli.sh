#!/bin/sh
# The command line as a whole: help, unknown commands and options, option values, and the
# nacre command with its table cache.
. tests/cli/lib.sh

stack=$tmp/bare.stack
write_lines "$stack" "ambient 1.0" "substrate 1.5"

# --- help -------------------------------------------------------------------------------

# help_check NAME ARGS...: exit 0, usage on stdout, nothing on stderr.
help_check() {
	_name=$1
	shift
	pr "$@"
	if [ "$status" -ne 0 ]; then
		fail "$_name" "expected exit 0, got $status: pearlrig $*"
	elif ! grep -q '^Usage: pearlrig' "$tmp/out"; then
		fail "$_name" "no 'Usage: pearlrig' line on stdout"
		diag_file "$tmp/out"
	elif [ -s "$tmp/err" ]; then
		fail "$_name" "help wrote to stderr"
		diag_file "$tmp/err"
	else
		pass "$_name"
	fi
}

help_check "pearlrig --help exits 0 with usage on stdout" --help
grep -q '^ *film ' "$tmp/out" && grep -q '^ *nacre ' "$tmp/out"
result "pearlrig --help lists the film and nacre commands" $?
help_check "pearlrig film --help exits 0 with usage on stdout" film --help
missing=
for o in --stack --theta --pol --lambda --mode --jitter --samples --seed --illuminant --format; do
	grep -qe "$o" "$tmp/out" || missing="$missing $o"
done
[ -z "$missing" ]
result "pearlrig film --help mentions every option" $? "missing:$missing"
help_check "pearlrig nacre --help exits 0 with usage on stdout" nacre --help
grep -q -e '--periods' "$tmp/out" && grep -q -e '--no-cache' "$tmp/out"
result "pearlrig nacre --help mentions --periods and --no-cache" $?
help_check "pearlrig film --help wins over other options" film --theta 0 --help

expect_error 2 "frobnicate" "unknown command exits 2 naming it" frobnicate
expect_status 2 "no command exits 2" "$PEARLRIG"

# --- unknown options and missing values ---------------------------------------------------

expect_error 2 "--bogus" "film: unknown long option exits 2 naming it" \
	film --stack "$stack" --theta 0 --bogus
expect_error 2 "-x" "film: unknown short option exits 2 naming it" \
	film --stack "$stack" --theta 0 -x
expect_error 2 "--bogus" "nacre: unknown option exits 2 naming it" nacre --bogus
expect_error 2 "--theta" "film: --theta without its value exits 2 naming it" \
	film --stack "$stack" --theta
expect_error 2 "--stack" "film: --stack without its value exits 2 naming it" \
	film --theta 0 --stack
expect_error 2 "--lambda" "film: --lambda without its value exits 2 naming it" \
	film --stack "$stack" --theta 0 --lambda
expect_error 2 "--periods" "nacre: --periods without its value exits 2 naming it" \
	nacre --periods
expect_error 2 "--theta" "film: missing --theta exits 2 naming it" film --stack "$stack"
expect_error 2 "--stack" "film: missing --stack exits 2 naming it" film --theta 0
expect_error 2 "stray" "film: a stray positional argument exits 2 naming it" \
	film --stack "$stack" --theta 0 stray
expect_error 2 "stray" "nacre: a stray positional argument exits 2 naming it" \
	nacre --periods 20 --angles 4 --samples 4 --no-cache stray

# --- film option values -------------------------------------------------------------------

# bad_film OPTION VALUE: a bad value exits 2, names the option, prints nothing on stdout.
bad_film() {
	expect_error 2 "$1" "film: $1 '$2' rejected naming $1" \
		film --stack "$stack" --theta 0 --lambda 500:500:1 "$1" "$2"
}

bad_film --theta 95
bad_film --theta abc
bad_film --theta -1
bad_film --theta ""
bad_film --theta 10x
bad_film --pol x
bad_film --pol S
bad_film --mode laser
bad_film --format xml
bad_film --illuminant X
bad_film --illuminant d50
bad_film --lambda 780:380:5
bad_film --lambda 380:780:0
bad_film --lambda 380:780:-5
bad_film --lambda 380:780
bad_film --lambda 380:780:5:1
bad_film --lambda a:b:c
bad_film --lambda 99:500:1
bad_film --lambda 380:5001:5
bad_film --lambda 100:5000:0.01
bad_film --lambda 380::5
bad_film --samples 0
bad_film --samples -3
bad_film --samples 2.5
bad_film --jitter -1
bad_film --jitter abc
bad_film --seed -1
bad_film --seed abc

# Values at the edges of what is allowed.
for v in 0 90 45.5; do
	pr film --stack "$stack" --theta "$v" --lambda 500:500:1
	result "film: --theta $v accepted" "$status" "exit $status"
done
for i in E D65 A LED-B3 LED-B5; do
	pr film --stack "$stack" --theta 0 --lambda 500:500:1 --illuminant "$i"
	result "film: --illuminant $i accepted" "$status" "exit $status"
done
for m in coherent incoherent partial; do
	pr film --stack "$stack" --theta 0 --lambda 500:500:1 --mode "$m" --samples 2
	result "film: --mode $m accepted" "$status" "exit $status"
done

# --- nacre ------------------------------------------------------------------------------

nacre_args="--periods 20 --angles 4 --samples 4"
cache=$tmp/nacre-cache

# nacre_run CACHE_DIR [MORE ARGS...]: a small nacre with PEARLRIG_CACHE_DIR=CACHE_DIR.
nacre_run() {
	_dir=$1
	shift
	# shellcheck disable=SC2086
	run env PEARLRIG_CACHE_DIR="$_dir" "$PEARLRIG" nacre $nacre_args "$@"
}

# stderr_says NAME WORD: the last run exited 0 and its stderr contains WORD.
stderr_says() {
	if [ "$status" -ne 0 ]; then
		fail "$1" "exit $status"
		diag_file "$tmp/err"
	elif grep -qw "$2" "$tmp/err"; then
		pass "$1"
	else
		fail "$1" "stderr does not say '$2'"
		diag_file "$tmp/err"
	fi
}

# same_stdout NAME FILE: the last run's stdout equals FILE.
same_stdout() {
	if [ -s "$2" ] && cmp -s "$2" "$tmp/out"; then
		pass "$1"
	else
		fail "$1" "stdout differs from the first run"
		diff "$2" "$tmp/out" | head -n 10 | sed 's/^/# /'
	fi
}

nacre_run "$cache"
stderr_says "nacre: first run builds the tables" built
cp "$tmp/out" "$tmp/nacre.first"
[ -s "$tmp/nacre.first" ]
result "nacre: first run prints a report" $?
set -- "$cache"/*
cache_file=$1
[ $# -eq 1 ] && [ -s "$cache_file" ]
result "nacre: first run writes one cache file in PEARLRIG_CACHE_DIR" $? "found: $*"

nacre_run "$cache"
stderr_says "nacre: second run loads the tables" loaded
same_stdout "nacre: loaded tables print the same report" "$tmp/nacre.first"

if [ -s "$cache_file" ]; then
	size=$(wc -c < "$cache_file")
	printf 'CORRUPTCORRUPT' |
		dd of="$cache_file" bs=1 seek=$((size / 2)) conv=notrunc 2> /dev/null
fi
nacre_run "$cache"
stderr_says "nacre: a cache file corrupted in the middle is rebuilt" rebuilt
same_stdout "nacre: rebuilt (corrupted) tables print the same report" "$tmp/nacre.first"
nacre_run "$cache"
stderr_says "nacre: the rebuilt cache file is loaded next time" loaded

if [ -s "$cache_file" ]; then
	dd if="$cache_file" of="$tmp/half" bs=$((size / 2)) count=1 2> /dev/null
	cp "$tmp/half" "$cache_file"
fi
nacre_run "$cache"
stderr_says "nacre: a truncated cache file is rebuilt" rebuilt
same_stdout "nacre: rebuilt (truncated) tables print the same report" "$tmp/nacre.first"

[ -f "$cache_file" ] && : > "$cache_file"
nacre_run "$cache"
stderr_says "nacre: an empty cache file is rebuilt" rebuilt
same_stdout "nacre: rebuilt (empty) tables print the same report" "$tmp/nacre.first"

nacre_run "$tmp/nocache" --no-cache
stderr_says "nacre: --no-cache builds the tables" built
same_stdout "nacre: --no-cache prints the same report" "$tmp/nacre.first"
[ ! -e "$tmp/nocache" ]
result "nacre: --no-cache writes nothing" $? "$(ls -R "$tmp/nocache" 2> /dev/null)"

nacre_run "$tmp/unused" --cache-dir "$tmp/explicit"
stderr_says "nacre: --cache-dir builds the tables" built
set -- "$tmp/explicit"/*
[ -s "$1" ] && [ ! -e "$tmp/unused" ]
result "nacre: --cache-dir writes there and not to PEARLRIG_CACHE_DIR" $?

# A cache directory that cannot exist (a regular file is in the way): still a report, a warning,
# and "built" (there was no stale or corrupt file to rebuild).
: > "$tmp/not-a-dir"
nacre_run "$tmp/not-a-dir"
if [ "$status" -eq 0 ] && cmp -s "$tmp/out" "$tmp/nacre.first" && grep -q warning "$tmp/err"
then
	pass "nacre: an unusable cache directory warns and prints the same report"
else
	fail "nacre: an unusable cache directory warns and prints the same report" "exit $status"
	diag_file "$tmp/err"
fi
stderr_says "nacre: an unusable cache directory says built, not rebuilt" built

nacre_run "$cache" --periods 21
stderr_says "nacre: other parameters do not load the cached tables" built

if have_python; then
	nacre_run "$cache" --format json
	if [ "$status" -eq 0 ] && "$PYTHON" -c '
import json, sys
d = json.load(sys.stdin)
for k in ("lambda_nm", "R", "color", "body", "highlight"):
    assert k in d, k
assert len(d["lambda_nm"]) == len(d["R"]) == 81
assert d["color"]["illuminant"] == "D65"
assert len(d["body"]) == len(d["highlight"]) == 4
' < "$tmp/out" 2> "$tmp/py.err"; then
		pass "nacre: --format json parses and has lambda_nm, R, color, body, highlight"
	else
		fail "nacre: --format json parses and has lambda_nm, R, color, body, highlight" \
			"exit $status"
		diag_file "$tmp/py.err"
	fi
else
	skip "nacre: --format json parses and has lambda_nm, R, color, body, highlight" \
		"no python3"
fi

# bad_nacre OPTION VALUE
bad_nacre() {
	expect_error 2 "$1" "nacre: $1 '$2' rejected naming $1" nacre --no-cache "$1" "$2"
}

bad_nacre --periods 0
bad_nacre --periods abc
bad_nacre --aragonite-nm -1
bad_nacre --aragonite-index 0.5
bad_nacre --samples 0
bad_nacre --angles 1
bad_nacre --seed -1
bad_nacre --illuminant X
bad_nacre --format xml

finish
