#!/bin/sh
# pearlrig brdf: the plane-of-incidence slice, the whole table, and bad input.
. tests/cli/lib.sh

small="--periods 3 --samples 20000"

pr brdf --help
result "brdf --help exits 0" "$status" "exit $status"

expect_error 2 "--method" "brdf: --method is required" brdf --theta-in 30
expect_error 2 "--theta-in" "brdf: --theta-in is required" brdf --method mc
expect_error 2 "--method" "brdf: an unknown method exits 2" brdf --method fast --theta-in 30
expect_error 2 "--theta-in" "brdf: --theta-in 95 exits 2" brdf --method mc --theta-in 95
expect_error 2 "--samples" "brdf: --samples 0 exits 2" brdf --method mc --theta-in 30 --samples 0
expect_error 2 "--sigma" "brdf: --sigma -1 exits 2" brdf --method mc --theta-in 30 --sigma -1
expect_error 2 "--format" "brdf: --format xml exits 2" brdf --method mc --theta-in 30 --format xml

for method in mc layered; do
	pr brdf --method $method --theta-in 30 $small
	result "brdf $method: exits 0" "$status" "exit $status" "$(head -n 3 "$tmp/err")"
	cp "$tmp/out" "$tmp/$method.csv"
	[ "$(head -n 1 "$tmp/$method.csv")" = "theta_out_deg,brdf,stderr" ]
	result "brdf $method: header theta_out_deg,brdf,stderr" $?
	awk -F, 'NR > 1 { n++; if ($1 < -90 || $1 > 90 || $2 < 0 || $3 < 0) bad++ }
		NR > 2 && $1 <= prev { bad++ } { prev = $1 }
		END { exit !(n == 80 && !bad) }' "$tmp/$method.csv"
	result "brdf $method: 80 rows, angles rising in [-90, 90], values >= 0" $?
	# the glow peaks on the mirror side, near the mirror direction
	peak=$(awk -F, 'NR > 1 && $2 > m { m = $2; a = $1 } END { print a }' "$tmp/$method.csv")
	awk -v a="$peak" 'BEGIN { exit !(a > 20 && a < 50) }'
	result "brdf $method: the peak is on the mirror side near 30 deg (at $peak)" $?
done
awk -F, 'NR > 1 && $3 != 0 { bad++ } END { exit bad }' "$tmp/layered.csv"
result "brdf layered: stderr is 0" $?
awk -F, 'NR > 1 && $2 > m { m = $2; s = $3 } END { exit !(s > 0 && s < 0.2 * m) }' \
	"$tmp/mc.csv"
result "brdf mc: the peak has a positive standard error well below its value" $?

pr brdf --method mc --theta-in 30 $small
cmp -s "$tmp/out" "$tmp/mc.csv"
result "brdf mc: the same seed gives the same slice" $?
pr brdf --method mc --theta-in 30 $small --seed 2
! cmp -s "$tmp/out" "$tmp/mc.csv"
result "brdf mc: another seed gives another slice" $?

pr brdf --method mc --theta-in 30 $small --table "$tmp/table.csv"
result "brdf --table: exits 0" "$status" "exit $status"
[ "$(head -n 1 "$tmp/table.csv")" = "theta_in_deg,theta_out_deg,phi_out_deg,brdf,stderr" ]
result "brdf --table: header" $?
[ "$(($(wc -l < "$tmp/table.csv") - 1))" -eq $((40 * 24)) ]
result "brdf --table: one row per bin (40 x 24)" $? "got $(wc -l < "$tmp/table.csv") lines"
expect_error 1 "$tmp/nodir/t.csv" "brdf --table: an unwritable path is named" \
	brdf --method layered --theta-in 30 --table "$tmp/nodir/t.csv"

pr brdf --method mc --theta-in 30 $small --format json
if have_python; then
	python3 -c 'import json,sys; d=json.load(sys.stdin); assert d["method"]=="mc" and len(d["brdf"])==80' \
		< "$tmp/out"
	result "brdf --format json: parses with 80 values" $?
else
	skip "brdf --format json: parses" "no python3"
fi

finish
