#!/bin/sh
# The whole rig on the simulator: inspect, lights, capture, calibrate; lights off after a
# normal exit, SIGTERM and an error; kill -9 leaves a sound database holding every reported
# pearl; grab timeouts retried then stored failed; calibrated diameters against the sim's
# truth; bad configs rejected with file:line; make run's command.
. tests/cli/lib.sh

repo=$(pwd)
rig=$tmp/rig.ini

# write_rig FILE [EXTRA LINES for [camera]] ...: a small, fast simulated rig (160 x 120 for
# most checks), its lights log, db and calibration in $tmp. BACKLIGHT=1: channel 4 is a
# backlight and the plan ends with a silhouette step, the one measured.
write_rig() {
	_f=$1
	shift
	if [ -n "${BACKLIGHT:-}" ]; then
		_ch=5 _bl="backlight = 4" _sil="[pattern silhouette]" _silon="on = 4"
		_steps="steps = ring:6000, right:10000, silhouette:1500" _measure="measure = silhouette"
	else
		_ch=4 _bl="# no backlight" _sil="# no silhouette" _silon="#"
		_steps="steps = ring:6000, right:10000" _measure="#"
	fi
	write_lines "$_f" \
		"[lights]" "driver = sim" "channels = $_ch" "$_bl" "log = lights.log" \
		"[camera]" "driver = sim" "width = ${W:-160}" "height = ${H:-120}" "seed = 3" \
		"vignetting = 0.2" "$@" \
		"[feeder]" "driver = sim" "count = ${COUNT:-6}" "seed = 5" \
		"diameter_mm_min = 6" "diameter_mm_max = 8" "aragonite_nm_min = 340" \
		"aragonite_nm_max = 360" "aragonite_nm_step = 20" "off_round_fraction = 0" \
		"nacre_periods = 20" "position_jitter_mm = 0.3" \
		"[geometry]" "focal_length_mm = 50" "camera_position_mm = 0, 0, 100" \
		"led.0 = 40, 0, 40" "led.1 = 0, 40, 40" "led.2 = -40, 0, 40" "led.3 = 0, -40, 40" \
		"[pattern ring]" "on = 0, 1, 2, 3" \
		"[pattern right]" "on = 0" \
		"$_sil" "$_silon" \
		"[plan]" "$_steps" "$_measure" "settle_ms = 0" \
		"[storage]" "db = results.db" \
		"[calibration]" "file = cal.ini" \
		"[station]" "retries = ${RETRIES:-2}" "grab_timeout_ms = 200"
}

# lights_off_last FILE: the last line of a lights log has every channel at 0.
lights_off_last() {
	[ -s "$1" ] && tail -n 1 "$1" | awk '{ if (NF < 2) exit 1
		for (i = 2; i <= NF; i++) if ($i != 0) exit 1 }'
}

json_lines() { # FILE: how many JSON lines (0 while it is not there yet: a run just started
	# in the background may not have opened its stdout, and wait_lines must then wait)
	if [ -f "$1" ]; then
		grep -c '^{' "$1" || true
	else
		echo 0
	fi
}

reset_run() {
	rm -f "$tmp/results.db" "$tmp/results.db-wal" "$tmp/results.db-shm" "$tmp/lights.log"
}

# --- help and bad input -----------------------------------------------------------------

for c in inspect lights capture calibrate; do
	pr "$c" --help
	[ "$status" -eq 0 ] && grep -q "^Usage: pearlrig $c" "$tmp/out" && [ ! -s "$tmp/err" ]
	result "pearlrig $c --help exits 0 with usage on stdout" $?
done
pr inspect --help
missing=
for o in --rig --count --db --save-frames; do
	grep -qe "$o" "$tmp/out" || missing="$missing $o"
done
[ -z "$missing" ]
result "pearlrig inspect --help mentions every option" $? "missing:$missing"
pr --help
grep -q '^ *inspect ' "$tmp/out" && grep -q '^ *calibrate ' "$tmp/out" &&
	! grep -q 'db-check' "$tmp/out"
result "pearlrig --help lists the rig commands (db-check stays hidden)" $?

write_rig "$rig"
expect_error 2 "--rig FILE is required" "inspect without --rig exits 2" inspect
expect_error 2 "--count" "inspect --count 0 exits 2 naming the option" inspect --no-grade --rig "$rig" --count 0
expect_error 2 "$tmp/nowhere.ini: " "a missing config exits 2 naming it" inspect --no-grade --rig "$tmp/nowhere.ini"
write_lines "$tmp/bad1.ini" "[camera]" "width = 160" "colour = red"
expect_error 2 "$tmp/bad1.ini:3: unknown key 'colour' in [camera]" \
	"an unknown key exits 2 with file:line" inspect --rig "$tmp/bad1.ini"
write_lines "$tmp/bad2.ini" "# rig" "[lights]" "channels = 2" "[kamera]" "width = 1"
expect_error 2 "$tmp/bad2.ini:4: unknown section [kamera]" \
	"an unknown section exits 2 with file:line" lights --rig "$tmp/bad2.ini" --set off
write_lines "$tmp/bad3.ini" "[pattern a]" "on = 0" "[plan]" "steps = a:100, b:5"
expect_error 2 "$tmp/bad3.ini:4: steps: no [pattern b]" \
	"a plan naming an unknown pattern exits 2 with file:line" capture --rig "$tmp/bad3.ini" \
	--pattern a --out "$tmp/x.png"
write_lines "$tmp/bad4.ini" "[plan]" "include = plans/missing.ini"
expect_error 2 "$tmp/bad4.ini:2: include" "a missing plan include exits 2 with file:line" \
	inspect --rig "$tmp/bad4.ini"
expect_error 2 "has no [pattern disco]" "lights --set with an unknown pattern exits 2" \
	lights --rig "$rig" --set disco

# --- lights -------------------------------------------------------------------------------

reset_run
pr lights --rig "$rig" --set ring --for 0
[ "$status" -eq 0 ] && grep -q '"power":\[1,1,1,1\]' "$tmp/out" &&
	grep -q ' 1 1 1 1$' "$tmp/lights.log" && lights_off_last "$tmp/lights.log"
result "lights --set ring switches all four on, then off at exit" $? \
	"status $status; log: $(tr '\n' '|' < "$tmp/lights.log" 2> /dev/null)"

# --- a normal run -------------------------------------------------------------------------

reset_run
pr inspect --no-grade --rig "$rig" --count 4
[ "$status" -eq 0 ] && [ "$(json_lines "$tmp/out")" -eq 4 ]
result "inspect --count 4 exits 0 with 4 JSON lines" $? "status $status"
cp "$tmp/out" "$tmp/normal.json"
grep -q 'pearls/s' "$tmp/err" && grep -q 'stage median' "$tmp/err" && grep -q '^pearl 4/4' "$tmp/err"
result "inspect prints progress and a summary with pearls/s and stage latencies on stderr" $?
grep -q '"truth_diameter_mm":' "$tmp/normal.json"
result "the JSON lines carry the sim's truth_diameter_mm" $?
lights_off_last "$tmp/lights.log"
result "lights off after a normal exit" $? "last: $(tail -n 1 "$tmp/lights.log" 2> /dev/null)"
grep -q ' 1 1 1 1$' "$tmp/lights.log" && grep -q ' 1 0 0 0$' "$tmp/lights.log"
result "the plan's patterns reached the lights" $?
pr db-check "$tmp/results.db" --list
[ "$status" -eq 0 ] && grep -q '^integrity ok$' "$tmp/out" && grep -q '^journal_mode wal$' "$tmp/out" &&
	grep -q '^pearls 4$' "$tmp/out" && [ "$(grep -c ' done$' "$tmp/out")" -eq 4 ]
result "the database passes integrity_check, is WAL, one row per pearl" $? "$(tr '\n' '|' < "$tmp/out")"

pr inspect --no-grade --rig "$rig" --count 2 --save-frames "$tmp/frames"
n=$(ls "$tmp/frames" 2> /dev/null | grep -c '\.png$')
[ "$status" -eq 0 ] && [ "$n" -eq 4 ] && [ "$(png_size "$(ls -d "$tmp"/frames/*.png | head -n 1)")" = "160 120" ] &&
	grep -q '"frames":\["' "$tmp/out"
result "--save-frames writes every step of every pearl as PNG and lists them" $? "status $status, $n PNGs"

# --- SIGTERM mid-run ------------------------------------------------------------------------

# start_run NAME ARGS...: pearlrig in the background, stdout in $tmp/NAME.out; pid in $pid
start_run() {
	_n=$1
	shift
	"$PEARLRIG" "$@" > "$tmp/$_n.out" 2> "$tmp/$_n.err" &
	pid=$!
}

# wait_lines FILE N: until FILE has N JSON lines (at most ~20 s)
wait_lines() {
	_i=0
	while [ "$(json_lines "$1")" -lt "$2" ] && [ $_i -lt 200 ]; do
		sleep 0.1
		_i=$((_i + 1))
	done
}

reset_run
COUNT=1000 write_rig "$tmp/long.ini"
start_run term inspect --no-grade --rig "$tmp/long.ini"
wait_lines "$tmp/term.out" 2
kill -TERM $pid
wait $pid
st=$?
[ "$st" -eq 0 ] && grep -q 'stopped by SIGTERM' "$tmp/term.err"
result "SIGTERM mid-run exits 0 with a summary" $? "status $st; $(tail -n 3 "$tmp/term.err" | tr '\n' '|')"
lights_off_last "$tmp/lights.log"
result "lights off after SIGTERM" $? "last: $(tail -n 1 "$tmp/lights.log" 2> /dev/null)"
reported=$(json_lines "$tmp/term.out")
pr db-check "$tmp/results.db"
[ "$status" -eq 0 ] && grep -q "^pearls $reported\$" "$tmp/out" && [ "$reported" -lt 1000 ]
result "after SIGTERM the database holds exactly the $reported reported pearls" $? "$(tr '\n' '|' < "$tmp/out")"

# --- kill -9 mid-run ------------------------------------------------------------------------

reset_run
start_run kill inspect --no-grade --rig "$tmp/long.ini"
wait_lines "$tmp/kill.out" 3
kill -9 $pid
wait $pid 2> /dev/null
pr db-check "$tmp/results.db" --list
[ "$status" -eq 0 ] && grep -q '^integrity ok$' "$tmp/out"
result "after kill -9 the database passes integrity_check" $? "$(head -n 5 "$tmp/out" | tr '\n' '|')"
missing=0
if have_python; then
	"$PYTHON" -c '
import json, sys
rows = set(tuple(l.split()[:2]) for l in open(sys.argv[2]) if l[0].isdigit())
bad = [l for l in open(sys.argv[1]) if l.startswith("{") and
       (str(json.loads(l)["run"]), str(json.loads(l)["seq"])) not in rows]
sys.exit(1 if bad else 0)' "$tmp/kill.out" "$tmp/out" || missing=1
else
	for s in $(sed -n 's/.*"seq":\([0-9]*\).*/\1/p' "$tmp/kill.out"); do
		grep -q "^1 $s " "$tmp/out" || missing=1
	done
fi
[ "$missing" -eq 0 ] && [ "$(json_lines "$tmp/kill.out")" -ge 3 ]
result "after kill -9 every pearl reported on stdout is in the database" $?

# --- faults ---------------------------------------------------------------------------------

reset_run
write_rig "$tmp/vanish.ini" "fault_vanish_after = 5"
pr inspect --no-grade --rig "$tmp/vanish.ini" --count 6
[ "$status" -eq 3 ] && grep -q 'camera vanished' "$tmp/err"
result "a vanished camera ends the run with exit 3 and says so" $? "status $status"
lights_off_last "$tmp/lights.log"
result "lights off after the camera vanished" $? "last: $(tail -n 1 "$tmp/lights.log" 2> /dev/null)"
grep -q '"seq":3,.*"status":"failed","reason":"camera vanished' "$tmp/out" &&
	[ "$(json_lines "$tmp/out")" -eq 3 ]
result "the pearl in the rig when the camera vanished is stored and reported as failed" $?

reset_run
RETRIES=0 write_rig "$tmp/timeout.ini" "fault_timeout_rate = 0.3"
pr inspect --no-grade --rig "$tmp/timeout.ini" --count 6
nfail=$(grep -c '"status":"failed","reason":"pattern [a-z]*: grab timed out after 1 attempts' "$tmp/out")
[ "$status" -eq 0 ] && [ "$nfail" -ge 1 ] && [ "$(json_lines "$tmp/out")" -eq 6 ]
result "with no retries, timed-out grabs store the pearl failed and the run goes on" $? \
	"status $status, $nfail failed"
pr db-check "$tmp/results.db" --list
[ "$(grep -c ' failed$' "$tmp/out")" -eq "$nfail" ]
result "the failed pearls are in the database as failed" $?
reset_run
RETRIES=6 write_rig "$tmp/retry.ini" "fault_timeout_rate = 0.3"
pr inspect --no-grade --rig "$tmp/retry.ini" --count 6
[ "$status" -eq 0 ] && [ "$(grep -c '"status":"done"' "$tmp/out")" -eq 6 ]
result "with retries, the same timeouts are retried and every pearl is done" $? "status $status"

# --- capture --------------------------------------------------------------------------------

reset_run
pr capture --rig "$rig" --pattern right --out "$tmp/frame.png"
[ "$status" -eq 0 ] && [ "$(png_size "$tmp/frame.png")" = "160 120" ] && lights_off_last "$tmp/lights.log"
result "capture writes one PNG frame and leaves the lights off" $? "status $status"
pr capture --rig "$rig" --pattern ring --out "$tmp/frame.pfm"
[ "$status" -eq 0 ] && [ "$(head -c 2 "$tmp/frame.pfm")" = "PF" ]
result "capture writes PFM" $?
pr capture --rig "$rig" --pattern right --out "$tmp/frame.JPG"
[ "$status" -eq 0 ] && [ "$(head -c 3 "$tmp/frame.JPG" | od -An -tx1 | tr -d ' ')" = "ffd8ff" ] &&
	lights_off_last "$tmp/lights.log"
result "capture --out X.JPG writes a JPEG (not PFM data) and leaves the lights off" $? \
	"status $status; $(head -c 2 "$tmp/frame.JPG")"
pr capture --rig "$rig" --pattern right --out "$tmp/frame.tiff"
[ "$status" -eq 2 ] && grep -qF -- "$tmp/frame.tiff" "$tmp/err" && [ ! -e "$tmp/frame.tiff" ]
result "capture --out with an unknown extension exits 2 naming the file, writes nothing" $? \
	"status $status; $(cat "$tmp/err")"
pr capture --help
grep -qF -- "--jpeg-quality Q  JPEG quality, an integer 1..100 (default 95" "$tmp/out"
result "capture --help documents --jpeg-quality" $?
# --jpeg-quality: every capture opens the rig afresh, so the sim feeder seats the first pearl of
# its seeded population ([feeder] seed = 5) and the camera grabs frame 0 of seed 3: the same
# frame each run, which quality 95 writing the default's bytes shows.
pr capture --rig "$rig" --pattern right --out "$tmp/default.jpg"
status_default=$status
pr capture --rig "$rig" --pattern right --out "$tmp/q95.jpg" --jpeg-quality 95
[ "$status_default" -eq 0 ] && [ "$status" -eq 0 ] && cmp -s "$tmp/default.jpg" "$tmp/q95.jpg"
result "capture --jpeg-quality 95 writes the default's file byte for byte (the same frame)" $? \
	"status $status_default, $status"
pr capture --rig "$rig" --pattern right --out "$tmp/q50.jpeg" --jpeg-quality 50
bytes_q50=$(file_bytes "$tmp/q50.jpeg" 2> /dev/null || echo none)
bytes_default=$(file_bytes "$tmp/default.jpg" 2> /dev/null || echo none)
[ "$status" -eq 0 ] && [ "$(jpeg_size "$tmp/q50.jpeg")" = "160 120" ] &&
	[ "$bytes_q50" -lt "$bytes_default" ] && lights_off_last "$tmp/lights.log"
result "capture --jpeg-quality 50 writes a valid JPEG smaller than the default quality's" $? \
	"status $status; $bytes_q50 bytes against $bytes_default; $(cat "$tmp/err")"
echo "# the same frame as JPEG: $bytes_default bytes at the default 95, $bytes_q50 at 50"
for bad in "0:0 is out of range [1, 100]" "101:101 is out of range [1, 100]" \
	"abc:'abc' is not an integer" "50x:'50x' is not an integer" "7.5:'7.5' is not an integer" \
	":'' is not an integer"; do
	value=${bad%%:*}
	rm -f "$tmp/bad-q.jpg"
	expect_error 2 "capture: --jpeg-quality: ${bad#*:}" \
		"capture --jpeg-quality '$value' exits 2 naming the option and the value" \
		capture --rig "$rig" --pattern right --out "$tmp/bad-q.jpg" --jpeg-quality "$value"
	[ ! -e "$tmp/bad-q.jpg" ]
	result "capture --jpeg-quality '$value' writes nothing" $?
done
reset_run
expect_error 2 "--jpeg-quality 50: --out $tmp/q50.png is not a JPEG" \
	"capture --jpeg-quality with a .png --out exits 2 naming both" \
	capture --rig "$rig" --pattern right --out "$tmp/q50.png" --jpeg-quality 50
[ ! -e "$tmp/q50.png" ] && [ ! -e "$tmp/lights.log" ]
result "capture --jpeg-quality with .png refuses before the rig is opened, writes nothing" $?

# --- calibration: diameters against the truth -----------------------------------------------

reset_run
rm -f "$tmp/cal.ini"
W=320 H=240 COUNT=12 write_rig "$tmp/cal-rig.ini"
pr calibrate --rig "$tmp/cal-rig.ini" --ball-mm 8 --white
[ "$status" -eq 0 ] && grep -q '^mm_per_px = 0\.0' "$tmp/cal.ini" && [ -s "$tmp/cal-flat.pfm" ] &&
	grep -q '"mm_per_px":' "$tmp/out"
result "calibrate writes mm_per_px and a flat field to the config's calibration file" $? \
	"status $status; $(tr '\n' '|' < "$tmp/err")"
lights_off_last "$tmp/lights.log"
result "lights off after calibrate" $?
pr inspect --no-grade --rig "$tmp/cal-rig.ini"
grep -q '(calibration), flat field' "$tmp/err"
result "inspect applies the calibration (scale and flat field)" $?
# Without a backlight, light round pearls (L* >= 85: white, cream, rose) within 0.1 mm of the
# truth; golden and dark pearls read smaller (their limb sinks into the dark enclosure).
awk -v tol=0.1 '
	/^\{/ {
		d = $0; sub(/.*"diameter_mm":/, "", d); sub(/,.*/, "", d)
		t = $0; sub(/.*"truth_diameter_mm":/, "", t); sub(/,.*/, "", t)
		l = $0; sub(/.*"lab":\[/, "", l); sub(/,.*/, "", l)
		if (l + 0 < 85) next
		n++; e = d - t; if (e < 0) e = -e
		if (e > tol) { bad++; print "# diameter " d " truth " t " (L* " l ")" }
	}
	END { print "# " n " light pearls compared"; exit !(n >= 5 && bad == 0) }' "$tmp/out" > "$tmp/cmp"
st=$?
cat "$tmp/cmp"
result "calibrated diameters of light round pearls are within 0.1 mm of the sim's truth" $st

# With a backlight: the outline from the silhouette, every round pearl within 0.1 mm, dark and
# golden ones too; the colour still from the front-lit ring step.
reset_run
BACKLIGHT=1 W=320 H=240 COUNT=24 write_rig "$tmp/bl-rig.ini"
grep -q '^outline = ring$' "$tmp/cal.ini" && pr inspect --no-grade --rig "$tmp/bl-rig.ini" --count 1 &&
	[ "$status" -eq 0 ] && grep -q 'warning: .*cal.ini: the scale was calibrated in the ring frame, but the outline is measured in the silhouette frame' "$tmp/err"
result "a scale calibrated front-lit is flagged when the outline is measured in a silhouette" $? \
	"$(tr '\n' '|' < "$tmp/err")"
reset_run
rm -f "$tmp/cal.ini" "$tmp/cal-flat.pfm"
pr calibrate --rig "$tmp/bl-rig.ini" --ball-mm 8 --white
[ "$status" -eq 0 ] && grep -q '^mm_per_px = 0\.0' "$tmp/cal.ini" && lights_off_last "$tmp/lights.log"
result "calibrate on a backlit rig (the ball's silhouette) writes mm_per_px, lights off after" $? \
	"status $status; $(tr '\n' '|' < "$tmp/err")"
pr inspect --no-grade --rig "$tmp/bl-rig.ini"
[ "$status" -eq 0 ] && grep -q 'outline from silhouette, backlit, colour from ring' "$tmp/err" &&
	grep -q '^outline = silhouette$' "$tmp/cal.ini" && ! grep -q 'warning' "$tmp/err" &&
	grep -q ' 0 0 0 0 1$' "$tmp/lights.log" && lights_off_last "$tmp/lights.log"
result "inspect on a backlit rig measures the outline in the silhouette step" $? "status $status"
awk -v tol=0.1 '
	/^\{/ {
		d = $0; sub(/.*"diameter_mm":/, "", d); sub(/,.*/, "", d)
		t = $0; sub(/.*"truth_diameter_mm":/, "", t); sub(/,.*/, "", t)
		l = $0; sub(/.*"lab":\[/, "", l); sub(/,.*/, "", l)
		n++; e = d - t; if (e < 0) e = -e
		if (l + 0 < 60) { dark++; if (e > dmax) dmax = e } else if (e > lmax) lmax = e
		if (e > tol) { bad++; print "# diameter " d " truth " t " (L* " l ")" }
	}
	END { printf "# %d pearls, %d with L* < 60: max |error| %.4f mm (L* < 60), %.4f mm (others)\n",
		n, dark, dmax, lmax
		exit !(n == 24 && dark >= 2 && bad == 0) }' "$tmp/out" > "$tmp/cmp"
st=$?
cat "$tmp/cmp"
result "backlit: calibrated diameters of every round pearl, dark ones too, within 0.1 mm of the truth" $st

# --- make run ---------------------------------------------------------------------------------

grep -q '^	$(PEARLRIG) inspect --rig config/sim.ini --count 20$' "$repo/Makefile"
result "make run is pearlrig inspect --rig config/sim.ini --count 20" $?
mkdir -p "$tmp/makerun"
# make run's command, graded, on fewer pearls (grading costs seconds a pearl)
(cd "$tmp/makerun" && "$PEARLRIG" inspect --rig "$repo/config/sim.ini" --count 3 > out 2> err)
st=$?
[ "$st" -eq 0 ] && [ "$(json_lines "$tmp/makerun/out")" -eq 3 ] &&
	grep -q '3 pearls in' "$tmp/makerun/err"
result "make run's graded inspection of simulated pearls works" $? "status $st; $(tail -n 3 "$tmp/makerun/err" | tr '\n' '|')"
grep 'pearls/s' "$tmp/makerun/err" | sed 's/^/# /'
[ "$(grep -c '"grading":{' "$tmp/makerun/out")" -eq 3 ] &&
	! grep -q '"status":"done"[^}]*"grading":{"status":"ungradable"' "$tmp/makerun/out"
result "every inspected pearl carries its grading, and no ungradable one is stored as done" $? \
	"$(head -c 600 "$tmp/makerun/out")"

finish
