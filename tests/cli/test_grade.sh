#!/bin/sh
# Grading on the simulated rig: grade a folder of frames written by capture and by
# inspect --save-frames; bad folders (a missing pattern, a garbage image, a wrong size) exit 2
# naming what and where; an empty seat is ungradable (no-pearl); references writes its frames
# and manifest and grade --references cross-checks against it; evaluate runs and prints its
# lines (text and JSON), perturbed too.
. tests/cli/lib.sh

repo=$(pwd)
rig=$tmp/rig.ini
cp "$repo/config/grades.ini" "$tmp/grades.ini"

# A small, fast simulated rig (160 x 120, a 50 mm lens: about 12 px per mm), cheap nacre
# tables (20 periods, two thicknesses), four front-lit patterns and a backlit silhouette (as
# config/sim.ini); grades.ini beside it (the default).
write_rig() { # FILE [EXTRA [grading] LINES...]
	_f=$1
	shift
	write_lines "$_f" \
		"[lights]" "driver = sim" "channels = 5" "backlight = 4" \
		"[camera]" "driver = sim" "width = 160" "height = 120" "seed = 3" \
		"vignetting = 0.1" \
		"[feeder]" "driver = sim" "count = 50" "seed = 5" \
		"diameter_mm_min = 6" "diameter_mm_max = 8" "aragonite_nm_min = 340" \
		"aragonite_nm_max = 360" "aragonite_nm_step = 20" "off_round_fraction = 0" \
		"nacre_periods = 20" "position_jitter_mm = 0.3" \
		"[geometry]" "focal_length_mm = 50" "camera_position_mm = 0, 0, 100" \
		"led.0 = 40, 0, 40" "led.1 = 0, 40, 40" "led.2 = -40, 0, 40" "led.3 = 0, -40, 40" \
		"[pattern ring]" "on = 0, 1, 2, 3" \
		"[pattern right]" "on = 0" \
		"[pattern top]" "on = 1" \
		"[pattern left-bottom]" "power = 0, 0, 1, 1, 0" \
		"[pattern silhouette]" "on = 4" \
		"[plan]" "steps = ring:3000, right:10000, top:10000, left-bottom:6000, silhouette:1500" \
		"measure = silhouette" "settle_ms = 0" \
		"[storage]" "db = results.db" \
		"[grading]" "aragonite_nm_min = 340" "aragonite_nm_max = 360" \
		"aragonite_nm_step = 20" "starts = 1" "max_evaluations = 40" "$@"
}
write_rig "$rig"

patterns="ring right top left-bottom silhouette"

json_field() { # FILE EXPR: print the Python expression over the JSON object j
	"$PYTHON" -c "import json, sys; j = json.load(open(sys.argv[1])); print($2)" "$1"
}

# --- help ----------------------------------------------------------------------------------

for c in grade references evaluate; do
	pr "$c" --help
	[ "$status" -eq 0 ] && grep -q "^Usage: pearlrig $c" "$tmp/out" && [ ! -s "$tmp/err" ]
	result "pearlrig $c --help exits 0 with usage on stdout" $?
done
pr --help
grep -q '^ *grade ' "$tmp/out" && grep -q '^ *references ' "$tmp/out" &&
	grep -q '^ *evaluate ' "$tmp/out"
result "pearlrig --help lists grade, references and evaluate" $?

# --- a folder from capture -----------------------------------------------------------------

mkdir -p "$tmp/cap"
ok=0
for p in $patterns; do
	pr capture --rig "$rig" --pattern "$p" --out "$tmp/cap/$p.png" || true
	[ "$status" -eq 0 ] || ok=1
done
result "capture writes one PNG per pattern of the plan" $ok "$(head -n 3 "$tmp/err")"

pr grade --rig "$rig" "$tmp/cap"
[ "$status" -eq 0 ] && [ "$(grep -c '^{' "$tmp/out")" -eq 1 ]
result "grade of a captured folder exits 0 with one JSON object" $? "$(head -n 5 "$tmp/err")"
cp "$tmp/out" "$tmp/grade1.json"
if have_python; then
	st=$(json_field "$tmp/grade1.json" "j['status']")
	case "$st" in
	graded)
		json_field "$tmp/grade1.json" "j['grade'] is not None and j['factors']['luster']['class'] and j['factors']['surface']['class'] and 'stderr' in j['parameters']['roughness_m'] and j['residual']['reduced_chi2'] > 0 and 0 <= j['confidence'] <= 1" > "$tmp/v"
		grep -qx True "$tmp/v"
		result "a graded pearl has a grade, factor classes, stderrs, a residual and a confidence" $? "$(head -c 600 "$tmp/grade1.json")"
		;;
	ungradable)
		json_field "$tmp/grade1.json" "j['reason'] is not None and j['grade'] is None" > "$tmp/v"
		grep -qx True "$tmp/v"
		result "an ungradable pearl says why and has no grade" $? "$(head -c 600 "$tmp/grade1.json")"
		;;
	*)
		fail "grade status is graded or ungradable" "got '$st'"
		;;
	esac
	# the diameter it fitted against the station's measurement of the same pearl
	pr inspect --rig "$rig" --count 1 --db "$tmp/one.db"
	truth=$(sed -n 's/.*"truth_diameter_mm":\([0-9.]*\).*/\1/p' "$tmp/out" | head -n 1)
	fitted=$(json_field "$tmp/grade1.json" "j['parameters']['diameter_mm']['value'] if j['parameters'] else 'none'")
	check_approx "the fitted diameter is the sim pearl's within 0.3 mm" "$fitted" "$truth" 0.3
else
	skip "a graded pearl has a grade, factor classes, stderrs, a residual and a confidence" "no python3"
	skip "the fitted diameter is the sim pearl's within 0.3 mm" "no python3"
fi

pr grade --rig "$rig" "$tmp/cap" --format text
[ "$status" -eq 0 ] && grep -Eq '^(graded [A-Z]+ \(confidence|ungradable: )' "$tmp/out"
result "grade --format text prints one line" $? "$(head -n 2 "$tmp/out")"

# --- a folder from inspect --save-frames ---------------------------------------------------

rm -f "$tmp/results.db"*
pr inspect --rig "$rig" --count 2 --save-frames "$tmp/saved"
[ "$status" -eq 0 ]
result "inspect --save-frames runs" $? "$(head -n 3 "$tmp/err")"
mkdir -p "$tmp/insp"
ok=0
for p in $patterns; do
	f=$(ls "$tmp/saved"/run*-pearl0002-*-"$p".png 2> /dev/null | head -n 1)
	[ -n "$f" ] && cp "$f" "$tmp/insp/$p.png" || ok=1
done
result "inspect saved a frame per pattern" $ok "$(ls "$tmp/saved" | head -n 8)"
pr grade --rig "$rig" "$tmp/insp"
[ "$status" -eq 0 ] && grep -Eq '^\{"status":"(graded|ungradable)"' "$tmp/out"
result "grade of frames saved by inspect exits 0 with a status" $? "$(head -n 3 "$tmp/err")"

# linear frames (capture --out X.pfm) grade the same way
mkdir -p "$tmp/pfm"
for p in $patterns; do
	pr capture --rig "$rig" --pattern "$p" --out "$tmp/pfm/$p.pfm"
done
pr grade --rig "$rig" "$tmp/pfm"
[ "$status" -eq 0 ] && grep -Eq '^\{"status":"(graded|ungradable)"' "$tmp/out"
result "grade reads linear PFM frames" $? "$(head -n 3 "$tmp/err")"

# JPEG frames (render --out X.jpg, quality 95, at the camera's size: one picture for every
# pattern) grade with their compression error: exit 0 with a status
mkdir -p "$tmp/jpg"
pr render --preset akoya-white --size 160x120 --out "$tmp/jpg/ring.jpg"
ok=$status
for p in $patterns; do
	[ "$p" = ring ] || cp "$tmp/jpg/ring.jpg" "$tmp/jpg/$p.jpg" || ok=1
done
result "render writes a JPEG of the camera's size for each pattern" $ok "$(head -n 3 "$tmp/err")"
pr grade --rig "$rig" "$tmp/jpg"
[ "$status" -eq 0 ] && grep -Eq '^\{"status":"(graded|ungradable)"' "$tmp/out"
result "grade reads JPEG frames and their compression error" $? "$(head -n 3 "$tmp/err")"
# a JPEG cut in its scan (OpenCV decodes it, filling in): libjpeg's reading of its
# coefficients refuses it, naming the file
mkdir -p "$tmp/cutjpg"
cp "$tmp/jpg/"*.jpg "$tmp/cutjpg/"
head -c $(($(file_bytes "$tmp/jpg/top.jpg") / 2)) "$tmp/jpg/top.jpg" > "$tmp/cutjpg/top.jpg"
expect_error 2 "$tmp/cutjpg/top.jpg: cannot read its JPEG quantisation and coefficients" \
	"a JPEG cut short exits 2 naming the file" grade --rig "$rig" "$tmp/cutjpg"

# --- bad folders ---------------------------------------------------------------------------

mkdir -p "$tmp/miss"
cp "$tmp/cap/ring.png" "$tmp/cap/right.png" "$tmp/cap/left-bottom.png" \
	"$tmp/cap/silhouette.png" "$tmp/miss/"
expect_error 2 "$tmp/miss: no image for the plan's pattern 'top'" \
	"a folder missing a pattern's image exits 2 naming the pattern and the folder" \
	grade --rig "$rig" "$tmp/miss"
mkdir -p "$tmp/garbage"
cp "$tmp/cap/"*.png "$tmp/garbage/"
echo "not an image" > "$tmp/garbage/right.png"
expect_error 2 "$tmp/garbage/right.png" "a garbage image exits 2 naming the file" \
	grade --rig "$rig" "$tmp/garbage"
mkdir -p "$tmp/small"
cp "$tmp/cap/"*.png "$tmp/small/"
pr render --preset akoya-white --size 64 --out "$tmp/small/top.png"
expect_error 2 "$tmp/small/top.png: 64 x 64" "an image of the wrong size exits 2 naming it" \
	grade --rig "$rig" "$tmp/small"
expect_error 2 "$tmp/none: " "a missing folder exits 2" grade --rig "$rig" "$tmp/none"
expect_error 2 "DIR is required" "grade without DIR exits 2" grade --rig "$rig"
expect_error 2 "--format 'xml'" "a bad --format exits 2" grade --rig "$rig" "$tmp/cap" --format xml

# the grade table and [grading] keys
write_rig "$tmp/badkey.ini" "colour_scale = 2"
expect_error 2 "$tmp/badkey.ini:52: unknown key 'colour_scale' in [grading]" \
	"an unknown [grading] key exits 2 with file:line" grade --rig "$tmp/badkey.ini" "$tmp/cap"
mkdir -p "$tmp/notable"
write_rig "$tmp/notable/rig.ini"
expect_error 2 "$tmp/notable/grades.ini" "a missing grade table exits 2 naming it" \
	grade --rig "$tmp/notable/rig.ini" "$tmp/cap"
printf '[luster]\nexcellent = 0.07\n' > "$tmp/badtable.ini"
write_rig "$tmp/badtab.ini" "table = badtable.ini"
expect_error 2 "$tmp/badtable.ini" "a bad grade table exits 2 naming it" \
	grade --rig "$tmp/badtab.ini" "$tmp/cap"

# --- an empty seat -------------------------------------------------------------------------

# the empty seat as the camera sees it: the same rig with a real (GPIO) feeder, which capture
# does not open, so no simulated pearl is seated; the backlight still shines
awk '/^driver = sim$/ && ++n == 3 { print "driver = gpiod"; print "bin_lines = 1, 2"; next }
	{ print }' "$rig" > "$tmp/noseat.ini"
mkdir -p "$tmp/empty"
ok=0
for p in $patterns; do
	pr capture --rig "$tmp/noseat.ini" --pattern "$p" --out "$tmp/empty/$p.png"
	[ "$status" -eq 0 ] || ok=1
done
result "capture of the empty seat" $ok "$(head -n 3 "$tmp/err")"
pr grade --rig "$rig" "$tmp/empty"
[ "$status" -eq 0 ] && grep -q '"status":"ungradable"' "$tmp/out" &&
	grep -q '"fit_status":"no-pearl"' "$tmp/out" && grep -q '"grade":null' "$tmp/out"
result "an empty frame is ungradable: no-pearl, exit 0" $? "$(head -c 400 "$tmp/out")" \
	"$(head -n 3 "$tmp/err")"
# and without the backlight the silhouette says nothing: bad-input, not a guess
{ printf 'PF\n160 120\n-1.0\n'; head -c $((160 * 120 * 12)) /dev/zero; } > "$tmp/empty/silhouette.pfm"
rm -f "$tmp/empty/silhouette.png"
pr grade --rig "$rig" "$tmp/empty"
[ "$status" -eq 0 ] && grep -q '"status":"ungradable"' "$tmp/out" &&
	grep -q '"fit_status":"bad-input"' "$tmp/out"
result "a dark silhouette (backlight off) is ungradable: bad-input" $? "$(head -c 400 "$tmp/out")"

# --- references ----------------------------------------------------------------------------

pr references --rig "$rig" --out "$tmp/refs"
refs_status=$status
[ "$refs_status" -eq 0 ] && [ -s "$tmp/refs/references.ini" ] &&
	grep -q '^\[references\]' "$tmp/refs/references.ini" &&
	grep -q '^\[reference luster-excellent-in\]' "$tmp/refs/references.ini" &&
	grep -q '^\[reference luster-excellent-out\]' "$tmp/refs/references.ini" &&
	grep -q '^fitted_ln_m_stderr = ' "$tmp/refs/references.ini"
result "references writes its manifest with a reference each side of a bound" $? \
	"exit $refs_status" "$(head -n 5 "$tmp/err")"
ok=0
for p in $patterns; do
	[ "$(png_size "$tmp/refs/luster-excellent-in/$p.png")" = "160 120" ] || ok=1
done
result "each reference has one camera-sized PNG per pattern" $ok
n_refs=$(grep -c '^\[reference ' "$tmp/refs/references.ini" 2> /dev/null || echo 0)
n_lines=$(grep -c 'intended' "$tmp/out" 2> /dev/null || echo 0)
[ "$n_refs" -ge 6 ] && [ "$n_refs" -eq "$n_lines" ]
result "references prints one line per reference" $? "$n_refs in the manifest, $n_lines lines"
# the in-side reference of the excellent bound is intended AAA under the shipped table
sed -n '/^\[reference luster-excellent-in\]/,/^\[/p' "$tmp/refs/references.ini" |
	grep -qx 'grade = AAA'
result "the reference inside the excellent bound is intended AAA" $?

pr grade --rig "$rig" "$tmp/cap" --references "$tmp/refs"
[ "$status" -eq 0 ]
result "grade --references exits 0" $? "$(head -n 3 "$tmp/err")"
if have_python && [ "$(json_field "$tmp/out" "j['status']")" = graded ]; then
	json_field "$tmp/out" "len(j['references']['grades']) >= 2 and j['references']['nearest'] is not None and isinstance(j['references']['disagreement'], bool) and all(g['distance'] >= 0 for g in j['references']['grades'])" > "$tmp/v"
	grep -qx True "$tmp/v"
	result "grade --references reports each grade's nearest reference and a disagreement flag" $? "$(head -c 800 "$tmp/out")"
else
	skip "grade --references reports each grade's nearest reference and a disagreement flag" "not graded or no python3"
fi
# a reference graded as pearlrig grade grades it agrees with the manifest
if have_python; then
	pr grade --rig "$rig" "$tmp/refs/luster-excellent-in"
	want=$(sed -n '/^\[reference luster-excellent-in\]/,/^\[/p' "$tmp/refs/references.ini" |
		sed -n 's/^fitted_roughness_m = //p')
	got=$(json_field "$tmp/out" "j['parameters']['roughness_m']['value'] if j['parameters'] else 'none'")
	check_approx "grading a reference folder gives the manifest's fitted roughness" "$got" "$want" 1e-6
fi
expect_error 2 "$tmp/cap/references.ini" "--references of a folder without a manifest exits 2" \
	grade --rig "$rig" "$tmp/cap" --references "$tmp/cap"

# --- evaluate ------------------------------------------------------------------------------

pr evaluate --rig "$rig" --count 4 --seed 7 --threads 2
cp "$tmp/out" "$tmp/eval.txt"
missing=
for l in "^pearls 4 " "^grade exact " "^more than one grade off " "^luster exact " \
	"^surface exact " "^diameter_mm error: mean " "^aragonite_nm error: " "^ln_m error: " \
	"^blemish_density_per_mm2 error: " "^ln_m error over its stderr: rms " \
	"^diameter_mm error over its stderr: " "^grade confidence: mean " "^ungradable " "pearls/s" "^confusion grade " \
	"^confusion luster " "^confusion surface "; do
	grep -q -e "$l" "$tmp/eval.txt" || missing="$missing '$l'"
done
[ "$status" -eq 0 ] && [ -z "$missing" ]
result "evaluate --count 4 runs and prints every line" $? "exit $status, missing:$missing" \
	"$(head -n 5 "$tmp/err")"
[ "$(grep -c '^pearl [0-9]*/4 ' "$tmp/err")" -eq 4 ]
result "evaluate prints a progress line per pearl on stderr" $? "$(head -n 6 "$tmp/err")"

pr evaluate --rig "$rig" --count 2 --seed 8 --threads 1 --format json --quiet \
	--perturb noise:2 --perturb jpeg:70
if have_python; then
	[ "$status" -eq 0 ] && json_field "$tmp/out" "j['pearls'] == 2 and j['perturb']['jpeg_quality'] == 70 and j['perturb']['noise_factor'] == 2 and 'luster' in j['confusion'] and 'grade_exact' in j['accuracy'] and j['speed']['pearls_per_second'] > 0" > "$tmp/v" &&
		grep -qx True "$tmp/v"
	result "evaluate --format json with perturbations" $? "$(head -c 600 "$tmp/out")" \
		"$(head -n 3 "$tmp/err")"
else
	[ "$status" -eq 0 ]
	result "evaluate --format json with perturbations" $?
fi
[ ! -s "$tmp/err" ] || ! grep -q '^pearl ' "$tmp/err"
result "evaluate --quiet prints no progress lines" $?

expect_error 2 "--perturb 'blur:2'" "an unknown perturbation exits 2" \
	evaluate --rig "$rig" --count 1 --seed 1 --perturb blur:2
expect_error 2 "--seed S is required" "evaluate without --seed exits 2" \
	evaluate --rig "$rig" --count 1
# the camera a V4L2 one (the second "driver = sim" is [camera]'s)
awk '/^driver = sim$/ && ++n == 2 { print "driver = v4l2"; next } { print }' "$rig" > "$tmp/real.ini"
expect_error 2 "evaluate runs the simulated rig" "evaluate of a rig that is not simulated exits 2" \
	evaluate --rig "$tmp/real.ini" --count 1 --seed 1

finish
