#!/bin/sh
# pearlrig render: options, pearl files, output files, determinism and --onto.
# Every render uses a small nacre (20 periods) from one pearl file, so the nacre tables are
# built once into $PEARLRIG_CACHE_DIR and loaded afterwards; presets (1000 periods, ~10 s to
# build) are only listed, refused when unknown, and applied through a pearl file that
# overrides their periods.
. tests/cli/lib.sh

small=$tmp/small.ini
write_lines "$small" "# a small nacre: fast tables" "[nacre]" "periods = 20"
blem=$tmp/blemished.ini
write_lines "$blem" "[nacre]" "periods = 20" "[surface]" "blemish_density_per_mm2 = 0.2"
presets="akoya-white akoya-rose south-sea-golden tahitian-black freshwater-white"

# render_ok NAME ARGS...: pearlrig render ARGS exits 0.
render_ok() {
	_name=$1
	shift
	pr render "$@"
	result "$_name" "$status" "exit $status: pearlrig render $*" "$(head -n 5 "$tmp/err")"
}

# The first render builds the tables (and must say so on stderr, not stdout).
pr render --pearl "$small" --size 64 --out "$tmp/first.png"
result "render: a small pearl file renders (exit 0)" "$status" "exit $status" \
	"$(head -n 5 "$tmp/err")"
[ ! -s "$tmp/out" ]
result "render: nothing on stdout when writing files" $?

# --- help and presets ---------------------------------------------------------------------

pr render --help
result "render --help exits 0" "$status" "exit $status"
grep -q '^Usage: pearlrig render' "$tmp/out"
result "render --help prints the usage on stdout" $?
missing=
for p in $presets; do
	grep -qw -- "$p" "$tmp/out" || missing="$missing $p"
done
[ -z "$missing" ]
result "render --help lists the presets" $? "missing:$missing"

pr render --list-presets
result "render --list-presets exits 0" "$status" "exit $status"
missing=
for p in $presets; do
	grep -q "^${p}[[:space:]]" "$tmp/out" || missing="$missing $p"
done
[ -z "$missing" ]
result "render --list-presets lists $presets" $? "missing:$missing"
[ "$(wc -l < "$tmp/out")" -eq 5 ]
result "render --list-presets prints one line a preset" $? "got $(wc -l < "$tmp/out") lines"

# --- bad options (exit 2, the message names the option) -----------------------------------

base="--pearl $small --size 64 --out $tmp/bad.png"
# bad_option TEXT NAME ARGS...: render $base ARGS exits 2 naming TEXT; no output file.
bad_option() {
	bo_text=$1
	bo_name=$2
	shift 2
	rm -f "$tmp/bad.png"
	# shellcheck disable=SC2086 # $base is split on purpose
	expect_error 2 "$bo_text" "option: $bo_name exits 2 naming $bo_text" render $base "$@"
	if [ -e "$tmp/bad.png" ]; then
		fail "option: $bo_name writes no output"
	fi
}

bad_option "--bogus" "an unknown option" --bogus
bad_option "--size" "--size 4" --size 4
bad_option "--size" "--size 10x" --size 10x
bad_option "--size" "--size abc" --size abc
bad_option "--size" "--size 64x4" --size 64x4
bad_option "--light" "--light 1 (one number)" --light 1
bad_option "--light" "--light a,b" --light a,b
bad_option "--light" "--light 0,200 (elevation over 180)" --light 0,200
bad_option "--light" "--light 0,30,-1 (negative power)" --light 0,30,-1
lights17=
i=0
while [ $i -lt 17 ]; do
	lights17="$lights17 --light 10,20"
	i=$((i + 1))
done
# shellcheck disable=SC2086 # one --light option per word pair
bad_option "--light" "17 lights" $lights17
bad_option "--depth" "--depth 1.5" --depth 1.5
bad_option "--luster" "--luster -0.1" --luster -0.1
bad_option "--grain" "--grain x" --grain x
bad_option "--body-color" "--body-color 1,2,3" --body-color 1,2,3
bad_option "--body-color" "--body-color 0.5,0.5" --body-color 0.5,0.5
bad_option "--aragonite-nm" "--aragonite-nm 10" --aragonite-nm 10
bad_option "--seed" "--seed -1" --seed -1
bad_option "--exposure" "--exposure -1" --exposure -1
bad_option "--illuminant" "--illuminant XYZ" --illuminant XYZ
bad_option "--preset" "--pearl and --preset together" --preset akoya-white
bad_option "--onto" "--onto without --at/--diameter" --onto "$tmp/first.png"
bad_option "--onto" "--onto without --diameter" --onto "$tmp/first.png" --at 10,10
bad_option "--at" "--at without --onto" --at 10,10
bad_option "--diameter" "--diameter without --onto" --diameter 10
bad_option "unexpected argument" "a stray argument" stray
expect_error 2 "--onto" "option: --onto without --out exits 2 naming --onto" \
	render --pearl "$small" --size 64 --onto "$tmp/first.png" --at 10,10 --diameter 10 \
	--pfm "$tmp/bad.pfm"
expect_error 2 "nothing to write" "option: no --out, --pfm or --components exits 2" \
	render --pearl "$small" --size 64
expect_error 2 "nope" "option: unknown --preset exits 2 naming it" \
	render --preset nope --size 64 --out "$tmp/bad.png"
grep -qF -- "--preset" "$tmp/err"
result "option: unknown --preset message names --preset" $? "$(cat "$tmp/err")"

# 16 lights are fine.
lights16=
i=0
while [ $i -lt 16 ]; do
	lights16="$lights16 --light $((i * 20)),$((i * 5)),0.1"
	i=$((i + 1))
done
# shellcheck disable=SC2086
render_ok "option: 16 lights render" --pearl "$small" --size 32 $lights16 --out "$tmp/l16.png"

# --- pearl files --------------------------------------------------------------------------

# pearl_error NAME LINE TEXT LINES...: a pearl file of LINES makes render exit 2 with a
# message containing FILE:LINE: and TEXT.
n_pearl=0
pearl_error() {
	pe_name=$1
	pe_line=$2
	pe_text=$3
	shift 3
	n_pearl=$((n_pearl + 1))
	pe_f=$tmp/err$n_pearl.ini
	write_lines "$pe_f" "$@"
	expect_error 2 "$pe_f:$pe_line:" \
		"pearl file: $pe_name exits 2 naming $(basename "$pe_f"):$pe_line" \
		render --pearl "$pe_f" --size 64 --out "$tmp/bad.png"
	grep -qiF -- "$pe_text" "$tmp/err"
	result "pearl file: $pe_name message mentions '$pe_text'" $? "$(cat "$tmp/err")"
}

pearl_error "unknown section" 4 "bogus" \
	"[nacre]" "periods = 20" "" "[bogus]" "x = 1"
pearl_error "unknown section with no keys" 3 "bogus" \
	"[nacre]" "periods = 20" "[bogus]"
pearl_error "unknown key" 5 "colour" \
	"# comment" "[nacre]" "periods = 20" "[pearl]" "colour = 1, 1, 1"
pearl_error "value not a number" 3 "diameter_mm" \
	"[pearl]" "; comment" "diameter_mm = seven" "[nacre]" "periods = 20"
pearl_error "diameter_mm = 100 out of range" 4 "diameter_mm" \
	"[nacre]" "periods = 20" "[pearl]" "diameter_mm = 100"
pearl_error "blur layers = 0 out of range" 4 "layers" \
	"[nacre]" "periods = 20" "[blur]" "layers = 0"
pearl_error "body_color with two values" 4 "body_color" \
	"[nacre]" "periods = 20" "[pearl]" "body_color = 0.5, 0.5"
pearl_error "body_color with four values" 4 "body_color" \
	"[nacre]" "periods = 20" "[pearl]" "body_color = 0.5, 0.5, 0.5, 0.5"
pearl_error "body_color with an empty field" 4 "body_color" \
	"[nacre]" "periods = 20" "[pearl]" "body_color = 0.5,,0.5,0.5"
pearl_error "a key set twice" 5 "twice" \
	"[nacre]" "periods = 20" "[pearl]" "seed = 1" "seed = 2"
pearl_error "a key set twice in a repeated section" 6 "periods" \
	"[nacre]" "periods = 20" "[pearl]" "diameter_mm = 5" "[nacre]" "periods = 30"
pearl_error "a line without '='" 4 "key = value" \
	"[nacre]" "periods = 20" "[pearl]" "diameter_mm 7"
pearl_error "periods = 2.5 (not an integer)" 3 "integer" \
	"# small" "[nacre]" "periods = 2.5"
pearl_error "seed = -3" 4 "seed" \
	"[nacre]" "periods = 20" "[pearl]" "seed = -3"
pearl_error "unknown preset" 4 "nope" \
	"[nacre]" "periods = 20" "[pearl]" "preset = nope"

expect_error 2 "$tmp/no-such.ini" "pearl file: a missing file exits 2 naming the path" \
	render --pearl "$tmp/no-such.ini" --size 64 --out "$tmp/bad.png"

write_lines "$tmp/comments.ini" "# a hash comment" "; a semicolon comment" "" "[nacre]" \
	"; inside a section" "periods = 20" "# last"
render_ok "pearl file: comments ('#' and ';' at line start) and blank lines accepted" \
	--pearl "$tmp/comments.ini" --size 64 --pfm "$tmp/comments.pfm"
render_ok "pearl file: the same pearl without comments" --pearl "$small" --size 64 \
	--pfm "$tmp/nocomments.pfm"
cmp -s "$tmp/comments.pfm" "$tmp/nocomments.pfm"
result "pearl file: comments change nothing in the image" $?

# A preset inside a file, its nacre cut to 20 periods (applied after the preset).
for p in akoya-white tahitian-black; do
	write_lines "$tmp/$p.ini" "[nacre]" "periods = 20" "[pearl]" "preset = $p"
	render_ok "pearl file: preset = $p renders" --pearl "$tmp/$p.ini" --size 48 \
		--pfm "$tmp/$p.pfm"
done
! cmp -s "$tmp/akoya-white.pfm" "$tmp/tahitian-black.pfm"
result "pearl file: presets akoya-white and tahitian-black give different images" $?

# --- outputs ------------------------------------------------------------------------------

render_ok "out: --out x.png exits 0" --pearl "$small" --size 64 --out "$tmp/x.png"
[ "$(magic_bytes "$tmp/x.png" 8)" = "89 50 4e 47 0d 0a 1a 0a" ]
result "out: --out x.png writes a PNG signature" $? "got $(magic_bytes "$tmp/x.png" 8)"
[ "$(png_size "$tmp/x.png")" = "64 64" ]
result "out: --size 64 gives a 64x64 PNG" $? "got '$(png_size "$tmp/x.png")'"

render_ok "out: --out x.jpg exits 0" --pearl "$small" --size 64 --out "$tmp/x.jpg"
[ "$(magic_bytes "$tmp/x.jpg" 3)" = "ff d8 ff" ]
result "out: --out x.jpg writes a JPEG (FF D8 FF)" $? "got $(magic_bytes "$tmp/x.jpg" 3)"

render_ok "out: --pfm with --size 48x32 exits 0" --pearl "$small" --size 48x32 \
	--pfm "$tmp/x.pfm" --out "$tmp/x48.png"
[ "$(sed -n 1p "$tmp/x.pfm")" = "PF" ]
result "out: the PFM's first line is PF" $? "got '$(sed -n 1p "$tmp/x.pfm" | head -c 20)'"
[ "$(sed -n 2p "$tmp/x.pfm")" = "48 32" ]
result "out: the PFM's second line is '48 32'" $? "got '$(sed -n 2p "$tmp/x.pfm" | head -c 20)'"
hdr=$(head -n 3 "$tmp/x.pfm" | wc -c | tr -d ' ')
want=$((hdr + 48 * 32 * 3 * 4))
[ "$(file_bytes "$tmp/x.pfm")" -eq "$want" ]
result "out: the PFM holds header + 48*32*3*4 bytes" $? \
	"got $(file_bytes "$tmp/x.pfm"), want $want"
[ "$(png_size "$tmp/x48.png")" = "48 32" ]
result "out: --size 48x32 gives a 48x32 PNG" $? "got '$(png_size "$tmp/x48.png")'"

render_ok "out: --components DIR exits 0" --pearl "$small" --size 48x32 \
	--components "$tmp/comp" --pfm "$tmp/comp.pfm"
want="blur.pfm blur.png composite.pfm composite.png diffuse.pfm diffuse.png highlight.pfm"
want="$want highlight.png interference.pfm interference.png mirror.pfm mirror.png"
want="$want texture.pfm texture.png"
# shellcheck disable=SC2012 # plain names only
got=$(cd "$tmp/comp" 2> /dev/null && ls | LC_ALL=C sort | tr '\n' ' ' | sed 's/ $//')
[ "$got" = "$want" ]
result "out: --components writes exactly the 7 images as .pfm and .png (14 files)" $? \
	"got: $got"
bad=
for f in "$tmp"/comp/*.png; do
	[ "$(png_size "$f")" = "48 32" ] || bad="$bad $(basename "$f")"
done
for f in "$tmp"/comp/*.pfm; do
	[ "$(sed -n 2p "$f")" = "48 32" ] || bad="$bad $(basename "$f")"
done
[ -z "$bad" ]
result "out: every component is 48x32" $? "wrong:$bad"
cmp -s "$tmp/comp/composite.pfm" "$tmp/comp.pfm"
result "out: components/composite.pfm equals --pfm" $?

pr render --pearl "$small" --size 64 --out "$tmp/no-such-dir/x.png"
[ "$status" -ne 0 ] && grep -qF -- "$tmp/no-such-dir/x.png" "$tmp/err"
result "out: --out into a missing directory fails naming the path" $? \
	"exit $status" "$(cat "$tmp/err")"
pr render --pearl "$small" --size 64 --pfm "$tmp/no-such-dir/x.pfm"
[ "$status" -ne 0 ] && grep -qF -- "$tmp/no-such-dir/x.pfm" "$tmp/err"
result "out: --pfm into a missing directory fails naming the path" $? \
	"exit $status" "$(cat "$tmp/err")"
pr render --pearl "$small" --size 64 --out "$tmp/x.bmpx"
[ "$status" -ne 0 ] && grep -qF -- "$tmp/x.bmpx" "$tmp/err"
result "out: --out with an unknown extension fails naming the path" $? \
	"exit $status" "$(cat "$tmp/err")"

# --- determinism --------------------------------------------------------------------------

pr render --pearl "$blem" --size 64 --grain 0.5 --seed 1 --pfm "$tmp/s1a.pfm"
pr render --pearl "$blem" --size 64 --grain 0.5 --seed 1 --pfm "$tmp/s1b.pfm"
[ -s "$tmp/s1a.pfm" ] && cmp -s "$tmp/s1a.pfm" "$tmp/s1b.pfm"
result "determinism: the same command twice gives byte-identical PFMs" $?
pr render --pearl "$blem" --size 64 --grain 0.5 --seed 2 --pfm "$tmp/s2.pfm"
[ -s "$tmp/s2.pfm" ] && ! cmp -s "$tmp/s1a.pfm" "$tmp/s2.pfm"
result "determinism: --seed 1 and --seed 2 differ (grain and blemishes)" $?
write_lines "$tmp/seed2.ini" "[nacre]" "periods = 20" "[surface]" \
	"blemish_density_per_mm2 = 0.2" "[pearl]" "seed = 2"
pr render --pearl "$tmp/seed2.ini" --size 64 --grain 0.5 --pfm "$tmp/s2file.pfm"
cmp -s "$tmp/s2.pfm" "$tmp/s2file.pfm"
result "determinism: [pearl] seed = 2 equals --seed 2" $?
pr render --pearl "$tmp/seed2.ini" --size 64 --grain 0.5 --seed 1 --pfm "$tmp/s1over.pfm"
cmp -s "$tmp/s1a.pfm" "$tmp/s1over.pfm"
result "determinism: --seed overrides the file's seed" $?

render_ok "determinism: --light 30,40 renders components" --pearl "$small" --size 64 \
	--light 30,40 --components "$tmp/la"
render_ok "determinism: --light 200,40 renders components" --pearl "$small" --size 64 \
	--light 200,40 --components "$tmp/lb"
[ -s "$tmp/la/composite.pfm" ] && ! cmp -s "$tmp/la/composite.pfm" "$tmp/lb/composite.pfm"
result "determinism: --light 30,40 and 200,40 give different composites" $?
[ -s "$tmp/la/interference.pfm" ] && cmp -s "$tmp/la/interference.pfm" \
	"$tmp/lb/interference.pfm"
result "determinism: --light 30,40 and 200,40 give byte-identical interference.pfm" $?

# --- --onto -------------------------------------------------------------------------------

render_ok "onto: make a 120x120 photo with render" --pearl "$small" --size 120 \
	--out "$tmp/photo.png"
render_ok "onto: --onto photo.png --at 60,60 --diameter 40 exits 0" --pearl "$small" \
	--onto "$tmp/photo.png" --at 60,60 --diameter 40 --out "$tmp/onto.png"
[ "$(magic_bytes "$tmp/onto.png" 8)" = "89 50 4e 47 0d 0a 1a 0a" ]
result "onto: writes a PNG" $?
[ "$(png_size "$tmp/onto.png")" = "120 120" ]
result "onto: the output has the photo's size (120x120)" $? "got '$(png_size "$tmp/onto.png")'"
! cmp -s "$tmp/onto.png" "$tmp/photo.png"
result "onto: the output differs from the photo" $?

render_ok "onto: make a 96x64 photo" --pearl "$small" --size 96x64 --out "$tmp/wide.png"
render_ok "onto: a pearl partly outside the photo exits 0" --pearl "$small" \
	--onto "$tmp/wide.png" --at 2,60 --diameter 50 --out "$tmp/onto-wide.png"
[ "$(png_size "$tmp/onto-wide.png")" = "96 64" ]
result "onto: the output has a non-square photo's size (96x64)" $? \
	"got '$(png_size "$tmp/onto-wide.png")'"
render_ok "onto: a pearl wholly outside the photo exits 0" --pearl "$small" \
	--onto "$tmp/wide.png" --at 500,-400 --diameter 20 --out "$tmp/onto-out.png"

echo "not an image" > "$tmp/text.png"
expect_error 2 "$tmp/text.png" "onto: a text file named .png exits 2 naming it" \
	render --pearl "$small" --onto "$tmp/text.png" --at 60,60 --diameter 40 \
	--out "$tmp/onto2.png"
[ ! -e "$tmp/onto2.png" ]
result "onto: an unreadable photo writes no output" $?
expect_error 2 "$tmp/missing.png" "onto: a missing photo exits 2 naming it" \
	render --pearl "$small" --onto "$tmp/missing.png" --at 60,60 --diameter 40 \
	--out "$tmp/onto2.png"

# --- shapes and the environment image ------------------------------------------------------

for shape in oval button drop baroque; do
	ratio=1.3
	[ "$shape" = button ] && ratio=0.75
	write_lines "$tmp/$shape.ini" "[nacre]" "periods = 20" "[pearl]" "shape = $shape" \
		"axis_ratio = $ratio" "taper = 0.2" "relief_amplitude = 0.1" \
		"orientation = 1, 0, 0, 60"
	render_ok "shape: a $shape pearl renders" --pearl "$tmp/$shape.ini" --size 64 \
		--pfm "$tmp/$shape.pfm"
done
! cmp -s "$tmp/oval.pfm" "$tmp/button.pfm"
result "shape: oval and button differ" $?
pearl_error "unknown shape" 2 "cube" "[pearl]" "shape = cube"
pearl_error "orientation with three numbers" 2 "orientation" "[pearl]" "orientation = 1, 0, 0"
pearl_error "orientation about a zero axis" 2 "axis" "[pearl]" "orientation = 0, 0, 0, 30"
pearl_error "axis_ratio out of range" 2 "axis_ratio" "[pearl]" "axis_ratio = 9"

# any colour PFM serves as a lat-long environment: use a render's own
render_ok "env: make a colour PFM" --pearl "$small" --size 32x16 --pfm "$tmp/env.pfm"
render_ok "env: the same pearl without --env" --pearl "$small" --size 64 \
	--components "$tmp/noenvc"
render_ok "env: --env FILE.pfm renders" --pearl "$small" --size 64 --env "$tmp/env.pfm" \
	--components "$tmp/envc"
cmp -s "$tmp/envc/diffuse.pfm" "$tmp/noenvc/diffuse.pfm"
result "env: the environment leaves the diffuse component alone" $?
! cmp -s "$tmp/envc/mirror.pfm" "$tmp/noenvc/mirror.pfm"
result "env: the environment changes the mirror component" $?
expect_error 2 "$tmp/missing.hdr" "env: a missing .hdr exits 2 naming it" \
	render --pearl "$small" --size 64 --env "$tmp/missing.hdr" --out "$tmp/e.png"
expect_error 2 "$tmp/text.png" "env: a file that is not .hdr or .pfm exits 2 naming it" \
	render --pearl "$small" --size 64 --env "$tmp/text.png" --out "$tmp/e.png"
echo "PF garbage" > "$tmp/bad.pfm"
expect_error 2 "$tmp/bad.pfm" "env: a corrupt PFM exits 2 naming it" \
	render --pearl "$small" --size 64 --env "$tmp/bad.pfm" --out "$tmp/e.png"

# --- blur models and the tolerance search (issue 4) ------------------------------------------
render_ok "blur: --blur off renders" --pearl "$small" --size 48 --components "$tmp/bluroff"
render_ok "blur: --blur mc renders (the MC table built once and cached)" --pearl "$small" \
	--size 48 --blur mc --components "$tmp/blurmc"
render_ok "blur: --blur layered renders" --pearl "$small" --size 48 --blur layered \
	--components "$tmp/blurlayered"
cmp -s "$tmp/bluroff/diffuse.pfm" "$tmp/blurmc/diffuse.pfm"
result "blur: the blur model leaves the diffuse component alone" $?
! cmp -s "$tmp/blurmc/blur.pfm" "$tmp/blurlayered/blur.pfm"
result "blur: mc and layered blurs differ" $?
expect_error 2 "--blur" "blur: an unknown --blur exits 2" \
	render --pearl "$small" --size 48 --blur fancy --out "$tmp/b.png"
expect_error 2 "--explain" "tolerance: --explain without --tolerance exits 2" \
	render --pearl "$small" --size 48 --explain --out "$tmp/b.png"
expect_error 2 "--tolerance" "tolerance: a tolerance that is not a number exits 2" \
	render --pearl "$small" --size 48 --tolerance much --out "$tmp/b.png"

finish
