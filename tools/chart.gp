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
# render.dat: 1 knob, 2 label, 3 ms/frame, 4 mean, 5 p95, 6 tables_s, 7 mc_s, 8 fit_s,
#             9 measured cost_s, 10 predicted_s, 11 tolerance (> 0: a --tolerance choice)
# render_choice.dat: 1 tol, 2 ms/frame, 3 cost_s, 4 max(mean,p95), 5 mean, 6 p95, 7 met,
#             8 predicted_s, 9, 10 cheapest other point within the tolerance, 11-12, 13 knobs
worst(m, p) = (m > p ? m : p)
other(x) = ($11 > 0 ? NaN : x)
set output sprintf('%s/speed-accuracy-render.png', outdir)
set terminal pngcairo size 1400,1050 font 'DejaVu Sans,9' enhanced
set multiplot layout 2,2 title 'Whole pearl (akoya-rose, 4 lights, 512 x 512, the pearl 410 px): {/Symbol D}E2000 against render\_quality\_reference (2 nm, 91 angles, 128 samples, MC 10^6, 4x4 supersampled)' font ',11'
set key top right box opaque font ',8' spacing 1.1
set ylabel '{/Symbol D}E2000 over the pearl''s pixels'
# the --tolerance choices: a star at max(mean, p95), a dashed line up to the tolerance and a bar at it
choices(xcol) = sprintf("f('render_choice.dat') using %d:4 with points pt 3 ps 2.2 lw 2 lc rgb '#000000' title '--tolerance choice (max of mean, p95)', '' using %d:4:(0):($1-$4) with vectors nohead dt 2 lw 1.5 lc rgb '#000000' notitle, '' using ($%d/1.35):1:($%d*1.35-$%d/1.35):(0) with vectors nohead lw 3 lc rgb '#2ca02c' title 'its tolerance', '' using %d:1:(sprintf('tol %%g', $1)) with labels offset char 0,0.8 font ',9:Bold' tc rgb '#2ca02c' notitle", xcol, xcol, xcol, xcol, xcol, xcol)
ch_ms = choices(2)
ch_pred = choices(8)
ch_cost = choices(3)

set title 'per frame: ms per 512² frame (s x s rays per pixel; fastest of 11, tables prepared, 2 threads)'
set xlabel 'ms per frame'
plot [5:1000] [0.2:40] \
     f('render_pareto_ms.dat') using 1:2 with lines lw 2 lc rgb '#999999' title 'Pareto front of max(mean, p95)', \
     f('render.dat') using (other($3)):(worst($4,$5)) with points pt 7 ps 0.8 lc rgb '#1f77b4' title 'max(mean, p95)', \
     '' using (other($3)):4 with points pt 6 ps 0.6 lc rgb '#d62728' title 'mean', \
     '' using (other($3)):(worst($4,$5)):2 with labels left offset char 0.6,0 font ',6' notitle, \
     @ch_ms

set key bottom left
set title 'per scene from cold, predicted: render\_quality\_cost (counted work: what the search minimises)'
set xlabel 'predicted cost: tables + Monte Carlo table + fit + one frame (s, idle 2-core machine)'
plot [0.05:400] [0.2:40] \
     f('render_pareto_predicted.dat') using 1:2 with lines lw 2 lc rgb '#999999' title 'Pareto front of max(mean, p95)', \
     f('render.dat') using (other($10)):(worst($4,$5)) with points pt 7 ps 0.8 lc rgb '#1f77b4' title 'max(mean, p95)', \
     '' using (other($10)):4 with points pt 6 ps 0.6 lc rgb '#d62728' title 'mean', \
     '' using (other($10)):(worst($4,$5)):2 with labels left offset char 0.6,0 font ',6' notitle, \
     f('render_ref.dat') using 5:(0.2):(0):(39.8) with vectors nohead dt 3 lc rgb '#555555' title 'the reference''s cost', \
     '' using 5:(0.25):(sprintf('reference %.0f s', $5)) with labels rotate left offset char -0.7,0 font ',7' tc rgb '#555555' notitle, \
     @ch_pred

set title 'per scene from cold, measured (tables built once, then cached; under load from other jobs)'
set xlabel 'measured cost: tables + Monte Carlo table + fit + one frame (s)'
plot [0.005:800] [0.2:40] \
     f('render_pareto_cost.dat') using 1:2 with lines lw 2 lc rgb '#999999' title 'Pareto front of max(mean, p95)', \
     f('render.dat') using (other($9)):(worst($4,$5)) with points pt 7 ps 0.8 lc rgb '#1f77b4' title 'max(mean, p95)', \
     '' using (other($9)):4 with points pt 6 ps 0.6 lc rgb '#d62728' title 'mean', \
     '' using (other($9)):(worst($4,$5)):2 with labels left offset char 0.6,0 font ',6' notitle, \
     f('render_ref.dat') using 4:(0.2):(0):(39.8) with vectors nohead dt 3 lc rgb '#555555' title 'the reference''s cost', \
     '' using 4:(0.25):(sprintf('reference %.0f s', $4)) with labels rotate left offset char -0.7,0 font ',7' tc rgb '#555555' notitle, \
     @ch_cost

set title 'the cost model: measured against predicted cold cost'
set xlabel 'predicted cost (s)'
set ylabel 'measured cost (s)'
set key top left
plot [0.005:800] [0.005:800] \
     x with lines dt 2 lc rgb '#999999' title 'measured = predicted', \
     f('render.dat') using (other($10)):9 with points pt 7 ps 0.8 lc rgb '#1f77b4' title 'chart points', \
     '' using (other($10)):9:2 with labels left offset char 0.6,0 font ',6' notitle, \
     f('render_choice.dat') using 8:3 with points pt 3 ps 2.2 lw 2 lc rgb '#000000' title '--tolerance choices', \
     '' using 8:3:(sprintf('tol %g', $1)) with labels offset char 0,0.8 font ',8' tc rgb '#2ca02c' notitle
unset multiplot
