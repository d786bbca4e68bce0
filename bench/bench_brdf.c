/* Blur BRDF benchmarks: Monte Carlo paths per second (20 periods, both cores), time to a table
 * with <= 2 % relative RMS standard error in the bins carrying 99 % of the reflected energy,
 * and the layered fit's time and residuals. Prints only. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <omp.h>

#include "bench_util.h"
#include "blur_layered.h"
#include "subsurface_mc.h"

struct bin_energy {
	double e, rel;
};

static int by_energy_desc(const void *a, const void *b)
{
	double x = ((const struct bin_energy *)a)->e, y = ((const struct bin_energy *)b)->e;

	return (x < y) - (x > y);
}

/* Relative RMS stderr over the most energetic bins that together carry 99 % of row a. */
static double rel_rms_99(const struct subsurface_mc_table *t, int a, int *bins_used)
{
	const struct subsurface_mc_params *p = &t->params;
	int n = p->theta_out_bins * p->phi_out_bins, used = 0;
	struct bin_energy *b = malloc(sizeof(*b) * n);
	double total = 0, acc = 0, s2 = 0;

	if (!b)
		return NAN;
	for (int j = 0; j < p->theta_out_bins; j++) {
		double lo = j * M_PI / 2 / p->theta_out_bins, hi = (j + 1) * M_PI / 2 / p->theta_out_bins;
		double proj = M_PI / p->phi_out_bins * (sin(hi) * sin(hi) - sin(lo) * sin(lo));

		for (int k = 0; k < p->phi_out_bins; k++) {
			int c = subsurface_mc_cell(p, a, j, k), i = j * p->phi_out_bins + k;

			b[i].e = t->brdf[c] * proj;
			b[i].rel = t->brdf[c] > 0 ? t->brdf_stderr[c] / t->brdf[c] : INFINITY;
			total += b[i].e;
		}
	}
	qsort(b, n, sizeof(*b), by_energy_desc);
	for (int i = 0; i < n && acc < 0.99 * total; i++, used++) {
		acc += b[i].e;
		s2 += b[i].rel * b[i].rel;
	}
	free(b);
	*bins_used = used;
	return used ? sqrt(s2 / used) : NAN;
}

int main(void)
{
	struct subsurface_mc_params p;
	struct subsurface_mc_table t;
	double t0, dt, rate[3];
	int bins = 0;

	subsurface_mc_params_default(&p);
	p.periods = 20;
	p.theta_in_count = 1;
	p.theta_in_deg[0] = 30;
	p.samples = 1000000;
	for (int r = 0; r < 3; r++) {
		p.seed = 1 + r;
		t0 = bench_now_s();
		if (subsurface_mc_build(&p, &t))
			return 1;
		rate[r] = p.samples / (bench_now_s() - t0);
		if (r == 0)
			printf("brdf mc: 20 periods, sigma %.2f, theta_in 30: %.1f events/path, "
			       "reflected %.4f, into nucleus %.4f, capped %.2g\n", p.sigma,
			       t.energy[0].mean_events, t.energy[0].reflected, t.energy[0].nucleus,
			       t.energy[0].capped);
		subsurface_mc_table_free(&t);
	}
	printf("brdf mc: %.2f M paths/s on %d threads (aim >= 2)\n", bench_median(rate, 3) / 1e6,
	       omp_get_max_threads());

	/* grow N until the bins carrying 99 % of the energy reach 2 % relative RMS stderr */
	for (p.samples = 100000; p.samples <= 256000000; p.samples *= 2) {
		double rms;

		t0 = bench_now_s();
		if (subsurface_mc_build(&p, &t))
			return 1;
		dt = bench_now_s() - t0;
		rms = rel_rms_99(&t, 0, &bins);
		subsurface_mc_table_free(&t);
		printf("brdf mc: N %llu: %.2f s, rel RMS stderr %.2f %% over %d bins (99 %% energy)\n",
		       (unsigned long long)p.samples, dt, 100 * rms, bins);
		if (rms <= 0.02) {
			printf("brdf mc: 2 %% reached at N = %llu in %.2f s (aim <= 10 s)\n",
			       (unsigned long long)p.samples, dt);
			break;
		}
		if (dt > 20) {
			printf("brdf mc: 2 %% not reached (stopped past 20 s per build)\n");
			break;
		}
	}

	/* fit the layered model to a 20-period table over θ_in = 0..80° */
	{
		struct blur_layered_params start;
		struct blur_layered_fit_options o;
		struct blur_layered_fit_result r0, r, r30;
		struct render_blur b;

		subsurface_mc_params_default(&p);
		p.periods = 20;
		p.samples = 200000;
		t0 = bench_now_s();
		if (subsurface_mc_build(&p, &t))
			return 1;
		printf("brdf fit: MC table 9 x %d x %d, %llu paths per theta_in: %.2f s\n",
		       p.theta_out_bins, p.phi_out_bins, (unsigned long long)p.samples,
		       bench_now_s() - t0);
		render_blur_default(&b);
		blur_layered_from_render(&b, sqrt(2) * p.sigma, &start);
		blur_layered_fit_options_default(&o);
		o.fit_m = 1;
		if (blur_layered_residual(&start, &t, o.sub, &r0))
			return 1;
		t0 = bench_now_s();
		if (blur_layered_fit(&t, &start, &o, &r))
			return 1;
		dt = bench_now_s() - t0;
		printf("brdf fit (all theta_in, m free): %.2f s, %d evaluations: growth %.3f decay %.3f "
		       "strength %.3f m %.4f\n", dt, r.evaluations, r.params.growth, r.params.decay,
		       r.params.strength, r.params.m);
		printf("brdf fit: relative L2 residual all %.3f (defaults %.3f); per theta_in:",
		       r.residual_all, r0.residual_all);
		for (int a = 0; a < p.theta_in_count; a++)
			printf(" %.0f:%.3f", p.theta_in_deg[a], r.residual[a]);
		printf("\n");
		o.theta_in_row = 3; /* 30° */
		t0 = bench_now_s();
		if (blur_layered_fit(&t, &start, &o, &r30))
			return 1;
		printf("brdf fit (30 deg only): %.2f s, residual %.3f (defaults %.3f)\n",
		       bench_now_s() - t0, r30.residual[3], r0.residual[3]);
		subsurface_mc_table_free(&t);
	}
	return 0;
}
