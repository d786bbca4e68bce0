# The speed–accuracy charts (issue 4) from the data bench/chart writes.
# Usage: gnuplot -e "dat='build/chart'; outdir='docs'" tools/chart.gp   (`make chart` does it)
if (!exists("dat")) dat = 'build/chart'
if (!exists("outdir")) outdir = 'docs'
f(name) = sprintf('%s/%s', dat, name)

set terminal pngcairo size 900,600 font 'DejaVu Sans,9' noenhanced
set logscale xy
set grid xtics ytics mxtics mytics lc rgb '#dddddd'
set key bottom left box opaque font ',8'
set format x '10^{%L}'
set format y '%g'
set termoption enhanced

# ---------------------------------------------------------------- blur alone
set output sprintf('%s/speed-accuracy-blur.png', outdir)
set multiplot layout 1,2 title 'Blur BRDF: relative L2 error against a converged Monte Carlo table (10 periods, {/Symbol s} = 0.1, 40 x 24 bins)'
do for [tag in "30 all"] {
	set title (tag eq '30' ? '{/Symbol q}_{in} = 30° (the paper''s)' : 'all {/Symbol q}_{in} = 0, 10, .., 80°')
	set xlabel 'build time (s)'
	set ylabel 'relative L2 error of the BRDF'
	stats f('blur'.tag.'_ref.dat') using 2 nooutput
	floor = STATS_min
	plot [1e-4:200] [0.002:2] \
	     f('blur'.tag.'_pareto.dat') using 1:2 with lines lw 2 lc rgb '#999999' title 'Pareto front', \
	     floor with lines dt 2 lc rgb '#aaaaaa' title 'reference''s own noise', \
	     f('blur'.tag.'_mc.dat') using 2:3 with linespoints pt 7 ps 0.9 lc rgb '#1f77b4' title 'Monte Carlo (N paths/row)', \
	     '' using 2:3:(sprintf('%.0e', $1)) with labels offset char 0,0.9 font ',7' tc rgb '#1f77b4' notitle, \
	     f('blur'.tag.'_layered_default.dat') using 2:3 with points pt 5 ps 0.9 lc rgb '#d62728' title 'layered, default parameters', \
	     '' using 2:3:(sprintf('L%d', $1)) with labels offset char 1.6,0 font ',7' tc rgb '#d62728' notitle, \
	     f('blur'.tag.'_layered_fit.dat') using 2:3 with points pt 9 ps 1.1 lc rgb '#2ca02c' title 'layered, fitted (NLopt)', \
	     '' using 2:3:(sprintf('L%d', $1)) with labels offset char 1.6,0 font ',7' tc rgb '#2ca02c' notitle
}
unset multiplot

# ---------------------------------------------------------------- whole pearl
set output sprintf('%s/speed-accuracy-render.png', outdir)
set multiplot layout 1,2 title 'Whole pearl (akoya-rose, 4 lights, 512 x 512): {/Symbol D}E2000 against the converged reference render'
set key bottom left
set title 'per frame: filled mean, open p95 over the pearl''s pixels'
set xlabel 'ms per 512² frame (median of 11, tables prepared)'
set ylabel '{/Symbol D}E2000'
plot [8:60] [0.3:40] \
     f('render_pareto_mean.dat') using 1:2 with lines lw 2 lc rgb '#999999' title 'Pareto front (mean)', \
     f('render.dat') using 3:5 with points pt 6 ps 0.8 lc rgb '#d62728' title 'p95', \
     f('render.dat') using 3:4 with points pt 7 ps 0.8 lc rgb '#1f77b4' title 'mean', \
     '' using 3:4:2 with labels left offset char 0.6,0 font ',6' notitle
set title 'per scene: table build time (nacre tables + MC table, cold)'
set xlabel 'table build time (s)'
set ylabel 'mean {/Symbol D}E2000'
plot [0.1:300] [0.3:40] \
     f('render_pareto_build.dat') using 1:2 with lines lw 2 lc rgb '#999999' title 'Pareto front', \
     f('render.dat') using ($6+$7):4 with points pt 7 ps 0.8 lc rgb '#1f77b4' title 'mean', \
     '' using ($6+$7):4:2 with labels left offset char 0.6,0 font ',6' notitle
unset multiplot
