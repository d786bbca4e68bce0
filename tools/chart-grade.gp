# The grader's speed against its accuracy (issue 6) from tools/chart-grade.sh's grade.dat.
# Usage: gnuplot -e "dat='build/chart'; outdir='docs'" tools/chart-grade.gp
# grade.dat: 1 label, 2 median CPU ms a pearl, 3 evaluations, 4 pearls, 5 gradable,
#            6 luster class right, 7 median |l error|, 8 largest, 9 surface right, 10 options
if (!exists("dat")) dat = 'build/chart'
if (!exists("outdir")) outdir = 'docs'
f = sprintf('%s/grade.dat', dat)

set terminal pngcairo size 1200,520 font 'DejaVu Sans,9' enhanced
set output sprintf('%s/speed-accuracy-grade.png', outdir)
set logscale x
set grid xtics ytics mxtics lc rgb '#dddddd'
set xlabel 'median CPU time to fit one pearl, one core (ms)'
set key bottom right box opaque font ',8'
# the points' numbers: the settings, in the file's order
names = system(sprintf("awk '{ printf \"%%d %%s\\n\", NR, $1 }' %s", f))
set label 2 names at graph 0.16, graph 0.66 left font ',7.5' front
set multiplot layout 1,2 title 'Grading (bench\_grade: the same simulated pearls, config/sim.ini plan, 640 x 480); each point one change of the fitter''s options' font ',10'

set title 'luster class right, share of all pearls (ungradable ones count as not right)'
set ylabel '% of pearls'
set arrow 1 from 150, graph 0 to 150, graph 1 nohead dt 2 lc rgb '#d62728'
set label 1 'aim 150 ms' at 150, graph 0.05 offset char 0.5,0 tc rgb '#d62728' font ',8'
plot [120:2500] [0:100] \
     f using 2:(100.0 * $6 / $4) with points pt 7 ps 1.1 lc rgb '#1f77b4' title 'luster right', \
     '' using 2:(100.0 * $5 / $4) with points pt 6 ps 1.1 lc rgb '#999999' title 'gradable', \
     '' using 2:(100.0 * $6 / $4):(sprintf('%d', $0 + 1)) with labels left offset char 0.5,0.4 font ',8' notitle

unset label 2
set title 'median |l error| of the gradable pearls'
set ylabel '|l error| (luster classes every 0.25)'
set logscale y
plot [120:2500] [0.001:0.5] \
     f using 2:7 with points pt 7 ps 1.1 lc rgb '#2ca02c' title 'median', \
     '' using 2:8 with points pt 6 ps 1.0 lc rgb '#2ca02c' title 'largest', \
     '' using 2:7:(sprintf('%d', $0 + 1)) with labels left offset char 0.5,0.4 font ',8' notitle
unset multiplot
