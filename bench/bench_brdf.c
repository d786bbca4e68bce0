/* Blur BRDF benchmarks: Monte Carlo paths per second (20 periods, both cores), time to a table
 * with <= 2 % relative RMS standard error in the bins carrying 99 % of the reflected energy —
 * for the default estimator (K facets at the surface) and the plain one-facet walk — and the
 * layered fit's time and residuals. Prints only. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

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

/* One build at p->samples; its wall time and the 99 %-energy relative RMS stderr of row 0. */
static int build_rms(const struct subsurface_mc_params *p, double *dt, double *rms, int *bins)
{
	struct subsurface_mc_table t;
	double t0 = bench_now_s();

	if (subsurface_mc_build(p, &t))
		return -1;
	*dt = bench_now_s() - t0;
	*rms = rel_rms_99(&t, 0, bins);
	subsurface_mc_table_free(&t);
	return 0;
}

/* Time to 2 %: a pilot build at N0 measures the relative RMS stderr r0; the N^−1/2 law
 * predicts N = N0 (r0 / 0.02)² (5 % margin, whole chunks); one build at that N verifies it
 * (re-predicted from the verifying build and retried, at most twice, if it falls short). */
static int time_to_2pc(struct subsurface_mc_params *p, uint64_t n0, const char *what)
{
	double dt, rms;
	int bins;

	p->samples = n0;
	if (build_rms(p, &dt, &rms, &bins))
		return -1;
	printf("brdf mc %s: pilot N %llu: %.2f s, rel RMS stderr %.2f %% over %d bins\n", what,
	       (unsigned long long)p->samples, dt, 100 * rms, bins);
	for (int tries = 0; tries < 3; tries++) {
		double want = (double)p->samples * (rms / 0.02) * (rms / 0.02) * 1.05;
		uint64_t n = ((uint64_t)want / SUBSURFACE_MC_CHUNK + 1) * SUBSURFACE_MC_CHUNK;

		if (rms <= 0.02 && tries == 0)
			n = p->samples; /* the pilot already meets it */
		if (n > SUBSURFACE_MC_MAX_SAMPLES) {
			printf("brdf mc %s: 2 %% needs N %.3g, past the limit\n", what, want);
			return 0;
		}
		p->samples = n;
		if (build_rms(p, &dt, &rms, &bins))
			return -1;
		printf("brdf mc %s: N %llu: %.2f s, rel RMS stderr %.2f %% over %d bins (99 %% "
		       "energy)\n", what, (unsigned long long)p->samples, dt, 100 * rms, bins);
		if (rms <= 0.02) {
			printf("brdf mc %s: 2 %% reached at N = %llu in %.2f s (aim <= 10 s)\n", what,
			       (unsigned long long)p->samples, dt);
			return 0;
		}
	}
	printf("brdf mc %s: 2 %% not reached\n", what);
	return 0;
}

/* Paths per second of one estimator on 1 thread, then every thread (median of 3 builds of
 * 4 x 10^5 paths), and per CPU second (what a thread does when the machine is shared). */
static int paths_per_second(struct subsurface_mc_params *p, const char *what, int threads,
			    int aim)
{
	double rate[3], cpu_rate[3];

	for (int nt = 1; nt <= threads; nt = nt < threads ? threads : nt + 1) {
		omp_set_num_threads(nt);
		p->samples = 400000;
		for (int r = 0; r < 3; r++) {
			struct subsurface_mc_table t;
			clock_t c0 = clock();
			double t0 = bench_now_s();

			p->seed = 1 + r;
			if (subsurface_mc_build(p, &t))
				return -1;
			rate[r] = p->samples / (bench_now_s() - t0);
			cpu_rate[r] = p->samples / ((double)(clock() - c0) / CLOCKS_PER_SEC);
			if (r == 0 && nt == 1)
				printf("brdf mc %s: 20 periods, sigma %.2f, theta_in 30: %.1f events/path, "
				       "reflected %.4f, into nucleus %.4f, capped %.2g\n", what,
				       p->sigma, t.energy[0].mean_events, t.energy[0].reflected,
				       t.energy[0].nucleus, t.energy[0].capped);
			subsurface_mc_table_free(&t);
		}
		printf("brdf mc %s: %.2f M paths/s on %d thread%s%s; %.2f M paths per CPU second\n",
		       what, bench_median(rate, 3) / 1e6, nt, nt > 1 ? "s" : "",
		       nt == threads && aim ? " (aim >= 2)" : "", bench_median(cpu_rate, 3) / 1e6);
	}
	omp_set_num_threads(threads);
	p->seed = 1;
	return 0;
}

int main(void)
{
	struct subsurface_mc_params p, plain;
	struct subsurface_mc_table t;
	double t0, dt;
	const int threads = omp_get_max_threads();

	subsurface_mc_params_default(&p);
	p.periods = 20;
	p.theta_in_count = 1;
	p.theta_in_deg[0] = 30;
	plain = p;
	plain.entry_facets = plain.exit_facets = 1;
	{
		char what[64];

		snprintf(what, sizeof(what), "(default, %d/%d facets)", p.entry_facets,
			 p.exit_facets);
		if (paths_per_second(&p, what, threads, 1) ||
		    paths_per_second(&plain, "(plain walk, 1 facet)", threads, 0))
			return 1;
	}

	/* time to a table whose bins carrying 99 % of the energy have <= 2 % relative RMS
	 * stderr: on the default 40 x 24 layout and a coarser 20 x 12 one, and for the plain walk
	 * on 40 x 24 (what the surface facets save) */
	if (time_to_2pc(&p, 500000, "40x24"))
		return 1;
	if (time_to_2pc(&plain, 2000000, "plain 40x24"))
		return 1;
	p.theta_out_bins = 20;
	p.phi_out_bins = 12;
	if (time_to_2pc(&p, 250000, "20x12"))
		return 1;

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
