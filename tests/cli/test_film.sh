#!/bin/sh
# pearlrig film: stack-file errors, the CSV and JSON output, and physics with closed forms.
. tests/cli/lib.sh

qw=data/stacks/quarter-wave.stack
bare=$tmp/bare.stack
write_lines "$bare" "# a bare air/glass interface" "ambient 1.0" "substrate 1.5"

# --- stack-file errors --------------------------------------------------------------------

# stack_error NAME LINE TEXT LINES...: a stack file of LINES makes film exit 2 with a
# message containing FILE:LINE: and TEXT.
n_stack=0
stack_error() {
	_name=$1
	_line=$2
	_text=$3
	shift 3
	n_stack=$((n_stack + 1))
	_f=$tmp/err$n_stack.stack
	write_lines "$_f" "$@"
	expect_error 2 "$_f:$_line:" "stack file: $_name exits 2 naming $(basename "$_f"):$_line" \
		film --stack "$_f" --theta 0
	grep -qiF -- "$_text" "$tmp/err"
	result "stack file: $_name message mentions '$_text'" $?
}

stack_error "unknown directive" 4 "lyer" \
	"# comment" "" "ambient 1.0" "lyer 1.5 0 100" "substrate 1.5"
stack_error "layer missing its thickness" 3 "thickness" \
	"ambient 1.0" "  # indented comment" "layer 1.5 0" "substrate 1.5"
stack_error "layer missing k and thickness" 2 "layer" \
	"ambient 1.0" "layer 1.5" "substrate 1.5"
stack_error "ambient without n" 2 "ambient" \
	"# x" "ambient" "substrate 1.5"
stack_error "negative thickness" 5 "negative" \
	"ambient 1.0" "repeat 2" "  layer 1.5 0 100" "end" "layer 1.5 0 -10" "substrate 1.5"
stack_error "non-numeric field" 2 "abc" \
	"ambient 1.0" "layer abc 0 100" "substrate 1.5"
stack_error "extra field" 2 "extra" \
	"ambient 1.0" "layer 1.5 0 100 7" "substrate 1.5"
stack_error "unclosed repeat" 3 "end" \
	"ambient 1.0" "substrate 1.5" "repeat 2" "  layer 1.5 0 100"
stack_error "unclosed outer repeat" 3 "end" \
	"ambient 1.0" "substrate 1.5" "repeat 2" " repeat 3" "  layer 1.5 0 100" " end"
stack_error "substrate inside repeat" 4 "substrate" \
	"ambient 1.0" "repeat 2" "  layer 1.5 0 100" "  substrate 1.5" "end"
stack_error "'end' without 'repeat'" 4 "end" \
	"ambient 1.0" "layer 1.5 0 100" "" "end" "substrate 1.5"
stack_error "repeat count 0" 2 "repeat" \
	"ambient 1.0" "repeat 0" "layer 1.5 0 100" "end" "substrate 1.5"
stack_error "absorbing ambient" 1 "ambient" \
	"ambient 1.0 0.1" "substrate 1.5"

# No ambient / no substrate: there is no line to blame, so any line of the file will do.
# stack_missing NAME WORD LINES...
stack_missing() {
	_name=$1
	_word=$2
	shift 2
	n_stack=$((n_stack + 1))
	_f=$tmp/err$n_stack.stack
	write_lines "$_f" "$@"
	_last=$#
	[ "$_last" -gt 0 ] || _last=1
	pr film --stack "$_f" --theta 0
	_loc=$(sed -n "s|^.*$_f:\([0-9][0-9]*\):.*\$|\1|p" "$tmp/err" | head -n 1)
	if [ "$status" -ne 2 ]; then
		fail "stack file: $_name exits 2 naming FILE:LINE" "exit $status"
		diag_file "$tmp/err"
	elif [ -z "$_loc" ] || [ "$_loc" -lt 1 ] || [ "$_loc" -gt "$_last" ]; then
		fail "stack file: $_name exits 2 naming FILE:LINE" "no $_f:LINE (1..$_last)"
		diag_file "$tmp/err"
	else
		pass "stack file: $_name exits 2 naming FILE:LINE"
	fi
	grep -qF -- "$_word" "$tmp/err"
	result "stack file: $_name message mentions '$_word'" $?
}

stack_missing "no ambient" ambient "# no ambient" "layer 1.5 0 100" "substrate 1.5"
stack_missing "no substrate" substrate "ambient 1.0" "layer 1.5 0 100" "# end"
stack_missing "empty file" ambient

expect_error 2 "$tmp/no-such.stack" "stack file: a nonexistent file exits 2 naming the path" \
	film --stack "$tmp/no-such.stack" --theta 0
mkdir "$tmp/dir.stack"
expect_error 2 "$tmp/dir.stack" "stack file: a directory exits 2 naming the path" \
	film --stack "$tmp/dir.stack" --theta 0
printf 'ambient 1.0\n\000\001\002\377\nsubstrate 1.5\n' > "$tmp/binary.stack"
expect_error 2 "$tmp/binary.stack" "stack file: a binary file exits 2 naming the path" \
	film --stack "$tmp/binary.stack" --theta 0

# Comments, blank lines, tabs, CRLF line ends and nested repeats are all fine.
printf 'ambient\t1.0  # air\r\n\r\n  repeat 2\r\n repeat 3 # inner\n layer 1.5 0 10\nend\nend\n' \
	> "$tmp/ok.stack"
printf 'substrate 1.5' >> "$tmp/ok.stack" # no final newline
pr film --stack "$tmp/ok.stack" --theta 0 --lambda 500:500:1
result "stack file: comments, blank lines, CRLF, nested repeats accepted" "$status" \
	"exit $status" "$(cat "$tmp/err")"

# --- CSV shape ----------------------------------------------------------------------------

pr film --stack "$qw" --theta 30
cp "$tmp/out" "$tmp/qw.csv"
result "csv: quarter-wave stack at 30 degrees exits 0" "$status" "exit $status"
[ "$(head -n 1 "$tmp/qw.csv")" = "lambda_nm,R,T" ]
result "csv: header is exactly lambda_nm,R,T" $? "got: $(head -n 1 "$tmp/qw.csv")"
rows=$(($(wc -l < "$tmp/qw.csv") - 1))
[ "$rows" -eq 81 ]
result "csv: 81 data rows by default" $? "got $rows"
awk -F, 'NR > 1 && $1 != 380 + 5 * (NR - 2) { bad = 1 } END { exit bad }' "$tmp/qw.csv"
result "csv: default wavelengths are 380, 385, ..., 780" $?

# csv_all_numbers FILE: every data row has 3 fields that parse as numbers.
num_re='^[-+]?([0-9]+[.]?[0-9]*|[.][0-9]+)([eE][-+]?[0-9]+)?$'
csv_all_numbers() {
	awk -F, -v re="$num_re" 'NR > 1 {
		if (NF != 3) { print "# line " NR ": " NF " fields"; bad = 1 }
		for (i = 1; i <= NF; i++)
			if ($i !~ re) { print "# line " NR ": not a number: " $i; bad = 1 }
	} END { exit bad }' "$1"
}
csv_all_numbers "$tmp/qw.csv" > "$tmp/diag"
result "csv: every value parses as a number" $?
cat "$tmp/diag"

awk -F, 'NR > 1 && ($2 < 0 || $2 > 1 || $3 < 0 || $3 > 1) { bad = 1 } END { exit bad }' \
	"$tmp/qw.csv"
result "csv: R and T in [0, 1]" $?

# r_plus_t FILE TOL: |R + T - 1| <= TOL on every row.
r_plus_t() {
	awk -F, -v tol="$2" 'NR > 1 { d = $2 + $3 - 1; if (d < 0) d = -d
		if (d > tol) { print "# " $0; bad = 1 } } END { exit bad }' "$1"
}
r_plus_t "$tmp/qw.csv" 1e-9 > "$tmp/diag"
result "csv: R + T = 1 within 1e-9 for a lossless stack (unpolarised, 30 deg)" $?
head -n 5 "$tmp/diag"
for pol in s p; do
	pr film --stack "$qw" --theta 60 --pol $pol --lambda 400:700:20
	r_plus_t "$tmp/out" 1e-9 > "$tmp/diag"
	result "csv: R + T = 1 within 1e-9 for a lossless stack (--pol $pol, 60 deg)" $?
	head -n 5 "$tmp/diag"
done
pr film --stack "$qw" --theta 20 --mode incoherent --lambda 400:700:20
r_plus_t "$tmp/out" 1e-9 > "$tmp/diag"
result "csv: R + T = 1 within 1e-9 for a lossless stack (incoherent)" $?
pr film --stack "$qw" --theta 20 --mode partial --jitter 10 --samples 4 --lambda 400:700:20
r_plus_t "$tmp/out" 1e-9 > "$tmp/diag"
result "csv: R + T = 1 within 1e-9 for a lossless stack (partial)" $?

# An absorbing layer: R + T < 1 (the rest is absorbed), both still in [0, 1].
abs=$tmp/absorbing.stack
write_lines "$abs" "ambient 1.0" "layer 2.0 0.5 40" "substrate 1.5"
pr film --stack "$abs" --theta 0 --lambda 400:700:50
awk -F, 'NR > 1 && !($2 >= 0 && $3 >= 0 && $2 + $3 < 1 - 1e-6) { bad = 1 }
	END { exit bad || NR != 8 }' "$tmp/out"
result "csv: an absorbing layer gives R + T < 1" $?

# Significant digits: a value that is not an exact short one (<= 3 digits, e.g. 0.04 or 1)
# must carry at least 12 significant digits.
awk -F, 'NR > 1 { for (i = 2; i <= 3; i++) {
		m = $i; sub(/[eE].*/, "", m); sub(/^[-+]/, "", m); sub(/[.]/, "", m)
		sub(/^0+/, "", m); sub(/0+$/, "", m)
		if (length(m) > 3 && length(m) < 12) { print "# line " NR ": " $i; bad = 1 }
	} } END { exit bad }' "$tmp/qw.csv" > "$tmp/diag"
result "csv: R and T printed with at least 12 significant digits" $?
head -n 5 "$tmp/diag"

pr film --stack "$qw" --theta 0 --lambda 400:700:10
rows=$(($(wc -l < "$tmp/out") - 1))
[ "$rows" -eq 31 ]
result "csv: --lambda 400:700:10 gives 31 rows" $? "got $rows"
[ "$(sed -n 2p "$tmp/out" | cut -d, -f1)" = 400 ] && [ "$(tail -n 1 "$tmp/out" | cut -d, -f1)" = 700 ]
result "csv: --lambda 400:700:10 runs from 400 to 700" $?
pr film --stack "$qw" --theta 0 --lambda 400:401:0.25
awk -F, 'NR > 1 && ($1 - (400 + 0.25 * (NR - 2)) > 1e-9 || (400 + 0.25 * (NR - 2)) - $1 > 1e-9) {
	bad = 1 } END { exit bad || NR != 6 }' "$tmp/out"
result "csv: --lambda 400:401:0.25 gives 400, 400.25, ..., 401" $?
pr film --stack "$qw" --theta 0 --lambda 400:402:0.75
awk 'END { exit NR != 4 }' "$tmp/out"
result "csv: --lambda 400:402:0.75 stops at the last sample below STOP (400, 400.75, 401.5)" $?

# --- physics (closed forms) ---------------------------------------------------------------

# all_rows FILE COLUMN WANT TOL: every data row's column is WANT within TOL.
all_rows() {
	awk -F, -v c="$2" -v w="$3" -v t="$4" 'NR > 1 { d = $c - w; if (d < 0) d = -d
		if (d > t) { print "# " $0; bad = 1 } } END { exit bad || NR < 2 }' "$1"
}

pr film --stack "$bare" --theta 0
all_rows "$tmp/out" 2 0.04 1e-12 > "$tmp/diag"
result "physics: bare 1.0/1.5 interface at normal incidence has R = 0.04 everywhere" $?
head -n 3 "$tmp/diag"
all_rows "$tmp/out" 3 0.96 1e-12 > "$tmp/diag"
result "physics: bare 1.0/1.5 interface at normal incidence has T = 0.96 everywhere" $?
for pol in s p; do
	pr film --stack "$bare" --theta 0 --pol $pol --lambda 400:700:100
	all_rows "$tmp/out" 2 0.04 1e-12 > /dev/null
	result "physics: bare interface at normal incidence has R = 0.04 for --pol $pol" $?
done

want=$(awk 'BEGIN { Y = (2.35 / 1.38) ^ 20 * 1.52; printf "%.17g", ((1 - Y) / (1 + Y)) ^ 2 }')
pr film --stack "$qw" --theta 0 --lambda 550:550:1
got=$(sed -n 2p "$tmp/out" | cut -d, -f2)
check_approx "physics: quarter-wave stack at 550 nm has R = ((1-Y)/(1+Y))^2" "$got" "$want" 1e-10

brewster=56.309932474020215
pr film --stack "$bare" --theta $brewster --pol p --lambda 400:700:100
awk -F, 'NR > 1 && !($2 < 1e-12) { bad = 1 } END { exit bad || NR < 2 }' "$tmp/out"
result "physics: --pol p at Brewster's angle atan(1.5) has R < 1e-12" $? \
	"$(sed -n 2p "$tmp/out")"
# At Brewster's angle r_s = -sin(theta_i - theta_t) = -(n^2 - 1) / (n^2 + 1).
rs=$(awk 'BEGIN { printf "%.17g", ((1.5^2 - 1) / (1.5^2 + 1)) ^ 2 }')
pr film --stack "$bare" --theta $brewster --pol s --lambda 400:700:100
awk -F, 'NR > 1 && !($2 > 0.1) { bad = 1 } END { exit bad || NR < 2 }' "$tmp/out"
result "physics: --pol s at Brewster's angle has R > 0.1" $? "$(sed -n 2p "$tmp/out")"
all_rows "$tmp/out" 2 "$rs" 1e-12 > /dev/null
result "physics: --pol s at Brewster's angle has R = ((n^2-1)/(n^2+1))^2" $? \
	"want $rs, got $(sed -n 2p "$tmp/out")"
pr film --stack "$bare" --theta $brewster --lambda 400:700:100
all_rows "$tmp/out" 2 "$(awk -v r="$rs" 'BEGIN { printf "%.17g", r / 2 }')" 1e-12 > /dev/null
result "physics: unpolarised at Brewster's angle has R = R_s / 2" $?

# Fresnel at 45 degrees on a bare 1.0/1.5 interface.
fresnel=$(awk 'BEGIN { n = 1.5; c = sqrt(0.5); s = sqrt(0.5); ct = sqrt(1 - (s / n) ^ 2)
	rs = (c - n * ct) / (c + n * ct); rp = (n * c - ct) / (n * c + ct)
	printf "%.17g %.17g %.17g", rs * rs, rp * rp, (rs * rs + rp * rp) / 2 }')
# shellcheck disable=SC2086 # split into Rs Rp Ru
set -- $fresnel
for pol in s p u; do
	pr film --stack "$bare" --theta 45 --pol $pol --lambda 400:700:100
	all_rows "$tmp/out" 2 "$1" 1e-12 > /dev/null
	result "physics: bare interface at 45 deg matches Fresnel (--pol $pol)" $? \
		"want $1, got $(sed -n 2p "$tmp/out")"
	shift
done
pr film --stack "$bare" --theta 90 --lambda 500:500:1
got=$(sed -n 2p "$tmp/out" | cut -d, -f2)
check_approx "physics: grazing incidence (90 deg) reflects everything" "$got" 1 1e-9

# An absorbing substrate at normal incidence: R = ((n-1)^2 + k^2) / ((n+1)^2 + k^2).
absub=$tmp/absub.stack
write_lines "$absub" "ambient 1.0" "substrate 1.5 0.8"
pr film --stack "$absub" --theta 0 --lambda 400:700:100
all_rows "$tmp/out" 2 "$(awk 'BEGIN { printf "%.17g", (0.25 + 0.64) / (6.25 + 0.64) }')" \
	1e-12 > /dev/null
result "physics: absorbing substrate at normal incidence has R = ((n-1)^2+k^2)/((n+1)^2+k^2)" $? \
	"got $(sed -n 2p "$tmp/out")"

# Zero-thickness layers, and layers matching the substrate, change nothing.
write_lines "$tmp/zero.stack" "ambient 1.0" "repeat 3" "layer 2.0 0 0" "end" \
	"layer 1.5 0 123" "substrate 1.5"
pr film --stack "$tmp/zero.stack" --theta 0 --lambda 400:700:50
all_rows "$tmp/out" 2 0.04 1e-12 > /dev/null
result "physics: zero-thickness and substrate-index layers leave R = 0.04" $?

# Reciprocity: a lossless stack transmits the same from either side at normal incidence.
write_lines "$tmp/rev.stack" "ambient 1.52" "repeat 10" "  layer 1.38 0 99.6376812" \
	"  layer 2.35 0 58.5106383" "end" "substrate 1.0"
pr film --stack "$qw" --theta 0 --lambda 400:700:10
cp "$tmp/out" "$tmp/fwd.csv"
pr film --stack "$tmp/rev.stack" --theta 0 --lambda 400:700:10
paste -d, "$tmp/fwd.csv" "$tmp/out" | awk -F, 'NR > 1 { d = $3 - $6; if (d < 0) d = -d
	if (d > 1e-12) bad = 1 } END { exit bad || NR != 32 }'
result "physics: the quarter-wave stack reversed transmits the same (reciprocity)" $?

# Incoherent and coherent agree when there are no layers.
pr film --stack "$bare" --theta 30 --mode incoherent
cp "$tmp/out" "$tmp/inc.csv"
pr film --stack "$bare" --theta 30
cmp -s "$tmp/out" "$tmp/inc.csv"
result "physics: with no layers, incoherent equals coherent" $?

tir=$tmp/tir.stack
write_lines "$tir" "ambient 1.5" "substrate 1.0"
for pol in u s p; do
	pr film --stack "$tir" --theta 60 --pol $pol
	all_rows "$tmp/out" 2 1 1e-12 > "$tmp/diag"
	result "physics: total internal reflection (1.5 -> 1.0 at 60 deg, --pol $pol) has R = 1" $?
	head -n 3 "$tmp/diag"
done
all_rows "$tmp/out" 3 0 1e-12 > /dev/null
result "physics: total internal reflection has T = 0" $?

# A thick free-standing slab added incoherently: R = 2 R1 / (1 + R1) with R1 = 0.04.
slab=$tmp/slab.stack
write_lines "$slab" "ambient 1.0" "layer 1.5 0 5000" "substrate 1.0"
pr film --stack "$slab" --theta 0 --mode incoherent --lambda 400:700:50
all_rows "$tmp/out" 2 "$(awk 'BEGIN { printf "%.17g", 0.08 / 1.04 }')" 1e-12 > "$tmp/diag"
result "physics: incoherent slab has R = 2 R1 / (1 + R1)" $?
head -n 3 "$tmp/diag"

# A half-wave layer (n d = 250 nm) is absent at 500 nm.
half=$tmp/half.stack
write_lines "$half" "ambient 1.0" "layer 2.0 0 125" "substrate 1.5"
pr film --stack "$half" --theta 0 --lambda 500:500:1
got=$(sed -n 2p "$tmp/out" | cut -d, -f2)
check_approx "physics: a half-wave layer leaves R = 0.04 at its design wavelength" "$got" 0.04 1e-12

pr film --stack "$qw" --theta 25 --mode coherent --lambda 400:700:5
cp "$tmp/out" "$tmp/coherent.csv"
pr film --stack "$qw" --theta 25 --mode partial --jitter 0 --samples 3 --lambda 400:700:5
cmp -s "$tmp/out" "$tmp/coherent.csv"
result "physics: --mode partial --jitter 0 equals --mode coherent exactly" $?

partial() { # SEED
	pr film --stack "$qw" --theta 10 --mode partial --jitter 8 --samples 4 --seed "$1" \
		--lambda 400:700:10
}
partial 7
cp "$tmp/out" "$tmp/p7a"
partial 7
cmp -s "$tmp/out" "$tmp/p7a" && [ "$status" -eq 0 ]
result "physics: --mode partial with the same --seed twice is identical" $?
partial 8
! cmp -s "$tmp/out" "$tmp/p7a" && [ "$status" -eq 0 ]
result "physics: --mode partial with a different --seed differs" $?
! cmp -s "$tmp/p7a" "$tmp/coherent.csv"
result "physics: --mode partial with --jitter differs from coherent" $?

# --- JSON ---------------------------------------------------------------------------------

if have_python; then
	pr film --stack "$qw" --theta 15 --format json
	if [ "$status" -eq 0 ] && "$PYTHON" -c 'import json,sys; json.load(sys.stdin)' \
		< "$tmp/out" 2> "$tmp/py.err"; then
		pass "json: output parses"
	else
		fail "json: output parses" "exit $status"
		diag_file "$tmp/py.err"
	fi
	"$PYTHON" -c '
import json, sys
d = json.load(sys.stdin)
for k in ("lambda_nm", "R", "T", "color"):
    assert k in d, "missing " + k
assert len(d["lambda_nm"]) == len(d["R"]) == len(d["T"]) == 81, "array lengths"
c = d["color"]
for k, n in (("XYZ", 3), ("xy", 2), ("srgb_linear", 3), ("srgb", 3)):
    assert k in c, "missing color." + k
    assert len(c[k]) == n and all(isinstance(v, (int, float)) for v in c[k]), k
assert c["illuminant"] == "D65", c["illuminant"]
' < "$tmp/out" 2> "$tmp/py.err"
	result "json: has lambda_nm, R, T and color{illuminant D65, XYZ, xy, srgb_linear, srgb}" $?
	diag_file "$tmp/py.err"

	# The JSON spectra are the CSV's, value for value.
	pr film --stack "$qw" --theta 15
	cp "$tmp/out" "$tmp/j.csv"
	pr film --stack "$qw" --theta 15 --format json
	"$PYTHON" -c '
import json, sys
d = json.load(open(sys.argv[1]))
rows = [l.strip().split(",") for l in open(sys.argv[2]).readlines()[1:]]
assert len(rows) == len(d["R"])
for (l, r, t), jl, jr, jt in zip(rows, d["lambda_nm"], d["R"], d["T"]):
    assert float(l) == jl and float(r) == jr and float(t) == jt, (l, r, t, jl, jr, jt)
' "$tmp/out" "$tmp/j.csv" 2> "$tmp/py.err"
	result "json: lambda_nm, R and T equal the CSV values" $?
	diag_file "$tmp/py.err"

	for i in E D65 A LED-B3 LED-B5; do
		pr film --stack "$qw" --theta 0 --lambda 400:700:10 --format json --illuminant $i
		"$PYTHON" -c '
import json, sys
c = json.load(sys.stdin)["color"]
assert c["illuminant"] == sys.argv[1], c["illuminant"]
' "$i" < "$tmp/out" 2> "$tmp/py.err"
		result "json: color.illuminant echoes --illuminant $i" $?
		diag_file "$tmp/py.err"
	done

	pr film --stack "$bare" --theta 0 --format json --illuminant E
	"$PYTHON" -c '
import json, sys
c = json.load(sys.stdin)["color"]
Y = c["XYZ"][1]
assert abs(Y - 0.04) <= 1e-6, "Y = %r" % Y
x, y = c["xy"]
assert abs(x - 1/3) <= 1e-3 and abs(y - 1/3) <= 1e-3, "xy = %r, %r" % (x, y)
X, Y, Z = c["XYZ"]
assert abs(x - X / (X + Y + Z)) <= 1e-9 and abs(y - Y / (X + Y + Z)) <= 1e-9, "xy vs XYZ"
' < "$tmp/out" 2> "$tmp/py.err"
	result "json: bare 1.0/1.5 interface under E has Y = 0.04 and xy = (1/3, 1/3)" $?
	diag_file "$tmp/py.err"

	# The colour integral is exact for any grid spanning 380-780 nm (R is constant here).
	for g in "380:780:20 D65" "300:900:7 A" "380:780:1 LED-B3"; do
		# shellcheck disable=SC2086 # split into grid and illuminant
		set -- $g
		pr film --stack "$bare" --theta 0 --format json --lambda "$1" --illuminant "$2"
		"$PYTHON" -c '
import json, sys
Y = json.load(sys.stdin)["color"]["XYZ"][1]
assert abs(Y - 0.04) <= 1e-9, "Y = %r" % Y
' < "$tmp/out" 2> "$tmp/py.err"
		result "json: R = 0.04 gives Y = 0.04 on --lambda $1 under $2" $?
		diag_file "$tmp/py.err"
	done

	pr film --stack "$bare" --theta 0 --format json --illuminant D65
	"$PYTHON" -c '
import json, sys
c = json.load(sys.stdin)["color"]
Y = c["XYZ"][1]
x, y = c["xy"]
assert abs(Y - 0.04) <= 1e-6, "Y = %r" % Y
assert abs(x - 0.3127) <= 2e-3 and abs(y - 0.3290) <= 2e-3, "xy = %r, %r" % (x, y)
lin, enc = c["srgb_linear"], c["srgb"]
for v in lin:
    assert abs(v - 0.04) <= 1e-3, "srgb_linear = %r" % lin
for l, e in zip(lin, enc):
    want = 12.92 * l if l <= 0.0031308 else 1.055 * l ** (1 / 2.4) - 0.055
    assert abs(e - want) <= 1e-9, "srgb %r is not the sRGB encoding of %r" % (enc, lin)
' < "$tmp/out" 2> "$tmp/py.err"
	result "json: bare interface under D65 is a grey of Y = 0.04 (xy, srgb_linear, srgb)" $?
	diag_file "$tmp/py.err"
else
	for n in "output parses" "has the keys" "equals the CSV" "illuminant E" "illuminant D65" \
		"illuminant A" "illuminant LED-B3" "illuminant LED-B5" "grid 380:780:20" \
		"grid 300:900:7" "grid 380:780:1" "bare interface under E" \
		"bare interface under D65"; do
		skip "json: $n" "no python3"
	done
fi

finish
