#!/bin/sh
# pearlrig optimize (issue 7): options and errors; a small simulated rig optimised end to end
# (report, plan file, contact sheet, objective plot); the plan file included by a rig config;
# the constraints held; one plan for one seed; candidate LEDs; and the MPI build under
# mpirun -np 2 giving the one-process plan byte for byte.
. tests/cli/lib.sh

repo=$(pwd)
rig=$tmp/rig.ini

# A small, fast simulated rig: 160 x 120, few nacre periods, four LEDs at 45 degrees; from the
# environment CHANNELS (default 4), BACKLIGHT (its channel, default none) and OFF_ROUND (the
# off-round share, default 0.3).
write_rig() { # FILE [PLAN LINES...]
	_f=$1
	shift
	write_lines "$_f" \
		"[lights]" "driver = sim" "channels = ${CHANNELS:-4}" \
		"${BACKLIGHT:+backlight = $BACKLIGHT}" \
		"[camera]" "driver = sim" "width = 160" "height = 120" "seed = 3" \
		"[feeder]" "driver = sim" "count = 10" "seed = 5" \
		"diameter_mm_min = 6" "diameter_mm_max = 8" "aragonite_nm_min = 340" \
		"aragonite_nm_max = 360" "aragonite_nm_step = 20" \
		"off_round_fraction = ${OFF_ROUND:-0.3}" \
		"nacre_periods = 20" "position_jitter_mm = 0.3" \
		"[geometry]" "focal_length_mm = 50" "camera_position_mm = 0, 0, 100" \
		"led.0 = 40, 0, 40" "led.1 = 0, 40, 40" "led.2 = -40, 0, 40" "led.3 = 0, -40, 40" \
		"[pattern ring]" "on = 0, 1, 2, 3" \
		"[pattern right]" "on = 0" \
		"$@"
}
write_rig "$rig" "[plan]" "steps = ring:3000, right:6000" "settle_ms = 0"
cp "$repo/config/grades.ini" "$tmp/grades.ini"

small="--population 3 --patterns 3 --restarts 1 --evals 60 --seed 4 --exact-check 2 --calibrate 0"

# --- help and bad input -------------------------------------------------------------------

pr optimize --help
[ "$status" -eq 0 ] && grep -q '^Usage: pearlrig optimize' "$tmp/out" && [ ! -s "$tmp/err" ]
result "optimize --help exits 0 with usage on stdout" $?
missing=
for o in --rig --out --population --patterns --budget-ms --seed --candidates --highlight-share \
	--min-direction-share --calibrate; do
	grep -qe "$o" "$tmp/out" || missing="$missing $o"
done
[ -z "$missing" ]
result "optimize --help names every option" $? "missing:$missing"
expect_error 2 "--out PLAN.ini is required" "optimize without --out exits 2" \
	optimize --rig "$rig"
expect_error 2 "--candidates 'ring:95:45'" "a ring above 90 degrees is refused" \
	optimize --rig "$rig" --out "$tmp/x.ini" --candidates ring:95:45
expect_error 2 "--patterns" "--patterns 0 is refused" \
	optimize --rig "$rig" --out "$tmp/x.ini" --patterns 0
expect_error 2 "min-direction-share 0" "two patterns cannot span three directions: exits 2" \
	optimize --rig "$rig" --out "$tmp/x.ini" --patterns 2
expect_error 2 "no-such.ini" "a missing rig file exits 2" \
	optimize --rig "$tmp/no-such.ini" --out "$tmp/x.ini"

# --- a whole optimisation -------------------------------------------------------------------

# shellcheck disable=SC2086
pr optimize --rig "$rig" $small --out "$tmp/plan.ini"
result "optimize on a small rig exits 0" "$status" "$(head -n 5 "$tmp/err")"
cp "$tmp/out" "$tmp/report.txt"
cp "$tmp/err" "$tmp/progress.txt"
grep -q "^objective (search's bound) *[0-9.e+-]* *[0-9.e+-]*$" "$tmp/report.txt"
result "the report gives the objective before and after" $?
grep -q '^sigma ln_roughness' "$tmp/report.txt" &&
	grep -q '^sigma blemish_density' "$tmp/report.txt" &&
	grep -q '^expected grade accuracy' "$tmp/report.txt"
result "the report gives the per-parameter bounds and the expected accuracy" $?
grep -q '^  opt-1 .*exposure.* ch[0-3] (el 45' "$tmp/report.txt"
result "the report names the chosen LEDs and powers" $?
grep -q '^optimize: greedy' "$tmp/progress.txt" && grep -q '^optimize: basis' "$tmp/progress.txt"
result "progress goes to stderr" $?

# the constraints: the brightest frame value at most 0.9, the capture time within the budget
peak=$(awk '/^brightest frame value/ { print $5 }' "$tmp/report.txt")
cap_ms=$(awk '/^front-lit capture ms/ { print $5 }' "$tmp/report.txt")
awk -v p="$peak" 'BEGIN { exit !(p + 0 > 0 && p + 0 <= 0.9 + 1e-9) }'
result "the optimised plan does not saturate (peak $peak)" $?
awk -v t="$cap_ms" 'BEGIN { exit !(t + 0 > 0 && t + 0 <= 9.0 + 1e-6) }'
result "the optimised plan keeps within the 9 ms budget ($cap_ms ms)" $?
share=$(awk '/^direction share/ { print $NF }' "$tmp/report.txt")
awk -v s="$share" 'BEGIN { exit !(s + 0 >= 0.35 - 1e-3) }'
result "the optimised plan lights from three directions (share $share, at least 0.35)" $?

# the files
[ -s "$tmp/plan.ini" ] && grep -q '^\[pattern opt-1\]' "$tmp/plan.ini" &&
	grep -q '^steps = opt-1:[0-9]*' "$tmp/plan.ini"
result "the plan file has patterns and a plan" $?
size=$(png_size "$tmp/plan.ini.sheet.png")
[ -n "$size" ]
result "the contact sheet is a PNG ($size)" $?
rows=$(echo "$size" | awk '{ print $2 }')
[ -n "$rows" ] && [ "$rows" -gt 0 ] && [ $((rows % 2)) -eq 0 ]
result "the contact sheet has the rig's row and the optimised row" $?
[ "$(grep -vc '^#' "$tmp/plan.ini.objective.dat")" -gt 10 ] &&
	awk '!/^#/ { if (NR > 3 && $2 > prev + 1e-12) bad = 1; prev = $2 } END { exit bad }' \
		"$tmp/plan.ini.objective.dat"
result "the objective trace never rises" $?
[ -n "$(png_size "$tmp/plan.ini.objective.png")" ]
result "the objective plot is a PNG" $?

# the plan is what a rig config includes: the lights take the pattern's powers
write_rig "$tmp/rig2.ini" "[plan]" "include = plan.ini" "settle_ms = 0"
pr lights --rig "$tmp/rig2.ini" --set opt-1 --for 0
want=$(awk '/^\[pattern opt-1\]/ { f = 1; next } f && /^power/ { sub(/^power = /, ""); print; exit }' \
	"$tmp/plan.ini")
got=$(sed -n 's/.*"power":\[\([^]]*\)\].*/\1/p' "$tmp/out")
[ "$status" -eq 0 ] && awk -v a="$want" -v b="$got" 'BEGIN {
	n = split(a, x, /, */); m = split(b, y, /,/); if (n != m || n != 4) exit 1
	for (i = 1; i <= n; i++) if (x[i] - y[i] > 1e-6 || y[i] - x[i] > 1e-6) exit 1 }'
result "a rig that includes the plan lights its patterns (want $want, got $got)" $? \
	"$(head -n 3 "$tmp/err")"

# one seed, one plan
# shellcheck disable=SC2086
pr optimize --rig "$rig" $small --out "$tmp/plan2.ini"
[ "$status" -eq 0 ] && cmp -s "$tmp/plan.ini" "$tmp/plan2.ini"
result "the same seed writes the same plan" $?

# candidate LEDs: a grazing ring joins the four
pr optimize --rig "$rig" --population 2 --patterns 3 --restarts 0 --evals 20 \
	--candidates ring:85:90 --out "$tmp/cand.ini"
[ "$status" -eq 0 ] && grep -q ', 8 LEDs (4 candidates)' "$tmp/out" &&
	awk '/^power/ { sub(/^power = /, ""); if (split($0, v, /, */) != 8) exit 1 }' \
		"$tmp/cand.ini"
result "candidate LEDs are searched and written as extra channels" $? "$(head -n 3 "$tmp/err")"
grep -q '^grain kappa under this plan: not measured: the plan uses candidate LEDs' \
	"$tmp/out" && ! grep -q '^grain_kappa' "$tmp/cand.ini" &&
	grep -q '^# the grader.s grain kappa under this plan is not measured' "$tmp/cand.ini"
result "a plan with candidate LEDs the rig lacks is not calibrated, and says so" $? \
	"$(grep kappa "$tmp/out")"

# a long plan still fits a rig config's lines (libinih: 198 characters) and loads
pr optimize --rig "$rig" --population 1 --patterns 15 --restarts 0 --evals 0 \
	--calibrate 0 --out "$tmp/long.ini"
long_status=$status
write_rig "$tmp/rig3.ini" "[plan]" "include = long.ini" "settle_ms = 0"
name=$(sed -n 's/^\[pattern \(.*\)\]$/\1/p' "$tmp/long.ini" | head -n 1)
pr lights --rig "$tmp/rig3.ini" --set "$name" --for 0
[ "$long_status" -eq 0 ] && [ "$status" -eq 0 ] &&
	[ "$(awk '{ if (length($0) > m) m = length($0) } END { print m }' "$tmp/long.ini")" -le 198 ]
result "a 15-pattern plan fits the config's lines and loads" $? "$(head -n 3 "$tmp/err")"

# a budget the silhouette-free plan cannot hold at the shortest exposure
expect_error 1 "no feasible plan" "an impossible budget exits 1" \
	optimize --rig "$rig" --population 1 --patterns 3 --budget-ms 0.001 --out "$tmp/x.ini"

# --- the grader's grain kappa under the plan ------------------------------------------------

# A rig that grades (a backlit silhouette for the outline, as config/sim.ini): optimize grades
# 8 pearls of seed 4 + 1 under its plan and writes the kappa their truth implies; evaluate on a
# rig including the plan, the same pearls, must measure the same kappa (the plan optimize
# graded in memory is the one the file holds) and its fitter must take the plan's.
write_grading_rig() { # FILE PLAN LINES...
	_g=$1
	shift
	CHANNELS=5 BACKLIGHT=4 OFF_ROUND=0 write_rig "$_g" \
		"[pattern top]" "on = 1" \
		"[pattern silhouette]" "on = 4" \
		"$@" \
		"[grading]" "aragonite_nm_min = 340" "aragonite_nm_max = 360" \
		"aragonite_nm_step = 20" "starts = 1" "max_evaluations = 40"
}
write_grading_rig "$tmp/grig.ini" "[plan]" \
	"steps = ring:3000, right:10000, top:10000, silhouette:1500" "measure = silhouette" \
	"settle_ms = 0"
pr optimize --rig "$tmp/grig.ini" --population 3 --patterns 4 --restarts 1 --evals 60 \
	--seed 4 --exact-check 2 --calibrate 8 --out "$tmp/gplan.ini"
cp "$tmp/out" "$tmp/greport.txt"
line=$(grep '^grain kappa under this plan: ' "$tmp/greport.txt")
k_opt=$(echo "$line" | sed -n 's/.*plan: \([0-9.na]*\) rms, sd \([0-9.na]*\), from \([0-9]*\) of 8 .*/\1 \2 \3/p')
[ "$status" -eq 0 ] && [ -n "$k_opt" ] && grep -q '(seed 5;' "$tmp/greport.txt"
result "optimize measures the plan's grain kappa on 8 pearls of seed 5" $? \
	"exit $status: $line" "$(head -n 3 "$tmp/err")"
write_grading_rig "$tmp/grig2.ini" "[plan]" "include = gplan.ini" "settle_ms = 0"
pr evaluate --rig "$tmp/grig2.ini" --count 8 --seed 5 --quiet
k_eval=$(sed -n 's/^grain kappa implied \([0-9.na]*\) rms, sd \([0-9.na]*\) (n \([0-9]*\) .*/\1 \2 \3/p' \
	"$tmp/out")
[ "$status" -eq 0 ] && [ -n "$k_eval" ] && [ "$k_opt" = "$k_eval" ]
result "evaluate on a rig including the plan measures the same kappa" $? \
	"optimize: $k_opt, evaluate: $k_eval" "$(head -n 3 "$tmp/err")"
n_opt=$(echo "$k_opt" | awk '{ print $3 }')
if [ "${n_opt:-0}" -ge 5 ]; then
	want=$(echo "$k_opt" | awk '{ printf "%.3f %.3f", $1, $2 }')
	got=$(awk '/^grain_kappa =/ { k = $3 } /^grain_kappa_sd =/ { s = $3 } END { print k, s }' \
		"$tmp/gplan.ini")
	fitter=$(sed -n "s/.*the fitter's \([0-9.]*\) +- \([0-9.]*\)).*/\1 \2/p" "$tmp/out")
	[ "$want" = "$got" ] && [ "$fitter" = "$(echo "$got" | awk '{ printf "%.2f %.2f", $1, $2 }')" ]
	result "the plan file carries the kappa and the grader takes it" $? \
		"report $want, plan file $got, fitter $fitter"
else
	fail "the plan file carries the kappa and the grader takes it" \
		"only ${n_opt:-0} pearls with grain fitted: the test's rig should give 5 or more"
fi

# --- MPI: two ranks, the one-process plan ---------------------------------------------------

mpi_bin=${PEARLRIG_MPI:-$(dirname "$PEARLRIG")/mpi/pearlrig}
if "$PEARLRIG" optimize --help 2> /dev/null | grep -q 'This is the MPI build'; then
	mpi_bin=$PEARLRIG
fi
if ! command -v mpirun > /dev/null 2>&1; then
	skip "mpirun -np 2 gives the one-process plan" "mpirun is not installed (openmpi-bin)"
elif [ ! -x "$mpi_bin" ]; then
	fail "mpirun -np 2 gives the one-process plan" "no MPI build at $mpi_bin (make mpi)"
else
	mpirun_flags=
	[ "$(id -u)" -eq 0 ] && mpirun_flags="--allow-run-as-root"
	# shellcheck disable=SC2086
	OMP_NUM_THREADS=1 run mpirun $mpirun_flags --oversubscribe -np 2 "$mpi_bin" optimize \
		--rig "$rig" $small --out "$tmp/plan-mpi.ini"
	[ "$status" -eq 0 ] && cmp -s "$tmp/plan.ini" "$tmp/plan-mpi.ini"
	result "mpirun -np 2 gives the one-process plan" $? "$(head -n 5 "$tmp/err")"
	grep -q '2 ranks' "$tmp/err"
	result "the MPI run used two ranks" $?
	diff "$tmp/report.txt" "$tmp/out" | grep -v 'plan evaluations in' | grep -q '^[<>]'
	[ $? -ne 0 ]
	result "the MPI report is the one-process report" $?
fi

finish
