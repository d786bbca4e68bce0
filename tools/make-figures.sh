#!/bin/sh
# Regenerate the README's pictures in docs/img/ from build/pearlrig.
# Needs ImageMagick (montage) for the contact sheet, and the sample photograph stuff.jpg
# from Debian's opencv-doc package (OpenCV's samples/data), fetched with apt-get download.
set -eu
cd "$(dirname "$0")/.."
pearlrig=build/pearlrig
out=docs/img
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$out"

# The paper's Fig. 2: each component and the composite, one rose Akoya under two lights.
$pearlrig render --preset akoya-rose --size 320 --light 45,30 --light 200,50,0.5 \
	--exposure 1.6 --components "$tmp/c"
for n in diffuse interference highlight mirror blur texture composite; do
	set -- "$@" -label "$n" "$tmp/c/$n.png"
done
montage "$@" -tile 7x1 -geometry 200x200+4+4 -background '#1b1b1b' -fill '#dddddd' \
	-pointsize 16 -quality 90 "$out/components.jpg"

# Pearls placed into a photograph, lit from the upper left as the photo is.
photo=/usr/share/doc/opencv-doc/examples/data/stuff.jpg
if [ ! -f "$photo" ]; then
	(cd "$tmp" && apt-get download opencv-doc > /dev/null && dpkg-deb -x opencv-doc_*.deb x)
	photo=$tmp/x/usr/share/doc/opencv-doc/examples/data/stuff.jpg
fi
$pearlrig render --preset akoya-rose --light 135,40 --exposure 2.6 \
	--onto "$photo" --at 505,365 --diameter 70 --out "$tmp/one.png"
$pearlrig render --preset tahitian-black --light 135,40 --exposure 2.6 \
	--onto "$tmp/one.png" --at 445,420 --diameter 62 --out "$tmp/two.png"
$pearlrig render --preset south-sea-golden --light 135,40 --exposure 2.6 \
	--onto "$tmp/two.png" --at 560,430 --diameter 78 --out "$out/onto-photo.jpg"
echo "wrote $out/components.jpg and $out/onto-photo.jpg"
