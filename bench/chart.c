/* The speed–accuracy charts of issue 4: measures every configuration, writes the data that
 * tools/chart.gp draws to <out>/NAME.dat (default build/chart) and prints a summary table.
 *
 *   blur:   relative L2 error of the BRDF (blur_layered_residual's projected-solid-angle
 *           measure) against a converged Monte Carlo table, against build time;
 *   render: mean and 95th-percentile ΔE2000 over the pearl's pixels against
 *           render_quality_reference (through core/render_quality, as the --tolerance search
 *           measures), against ms per 512² frame, the predicted cost from cold
 *           (render_quality_cost) and the measured one (cold table builds + one frame); the
 *           --tolerance choices for 0.5, 1, 2 and 5 on the same scene are points of their own
 *           (render_choice.dat), checked against the reference and the other points.
 *
 * The converged tables are cached under <out>/cache, so a rerun measures only the points.
 * Usage: chart [--out DIR] [--blur-only | --render-only] [--quick] */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include <omp.h>

#include "bench_util.h"
#include "blur_layered.h"
#include "colour.h"
#include "nacre.h"
#include "pearl_preset.h"
#include "render.h"
#include "render_quality.h"
#include "subsurface_mc.h"

static const char *out_dir = "build/chart";
static char cache_dir[512];
static int quick;

static FILE *open_dat(const char *name, const char *header)
{
	char path[600];
	FILE *f;

	snprintf(path, sizeof(path), "%s/%s", out_dir, name);
	f = fopen(path, "w");
	if (!f) {
		perror(path);
		exit(1);
	}
	fprintf(f, "# %s\n", header);
	return f;
}

/* ---- Pareto front: the points no other point beats on both time and error ---- */

struct point {
	double t, err;
	char label[48];
};

static int by_time(const void *a, const void *b)
{
	const struct point *x = a, *y = b;

	if (x->t != y->t)
		return (x->t > y->t) - (x->t < y->t);
	return (x->err > y->err) - (x->err < y->err);
}

/* Sorts pts by time; writes the front (time err label) and returns its size. */
static int write_pareto(struct point *pts, int n, const char *name)
{
	FILE *f = open_dat(name, "Pareto front: time error label");
	double best = INFINITY;
	int k = 0;

	qsort(pts, n, sizeof(*pts), by_time);
	for (int i = 0; i < n; i++)
		if (isfinite(pts[i].err) && pts[i].err < best) {
			best = pts[i].err;
			fprintf(f, "%.6g %.6g \"%s\"\n", pts[i].t, pts[i].err, pts[i].label);
			k++;
		}
	fclose(f);
	return k;
}

/* ---- blur alone ---- */

static double bin_proj(const struct subsurface_mc_params *p, int j)
{
	double lo = j * 0.5 * M_PI / p->theta_out_bins, hi = (j + 1) * 0.5 * M_PI / p->theta_out_bins;

	return M_PI / p->phi_out_bins * (sin(hi) * sin(hi) - sin(lo) * sin(lo));
}

/* ‖f − f_ref‖ / ‖f_ref‖ over every row and bin, weights ∫_bin cos dω (both halves), as
 * blur_layered_residual measures the layered model. *own: the same ratio with the table's own
 * stderr in place of f − f_ref (what the table says its error is). */
static double rel_l2(const struct subsurface_mc_table *t, const struct subsurface_mc_table *ref,
		     const double *f_alt, double *own)
{
	const struct subsurface_mc_params *p = &ref->params;
	double num = 0, den = 0, se = 0;

	for (int a = 0; a < p->theta_in_count; a++)
		for (int j = 0; j < p->theta_out_bins; j++)
			for (int k = 0; k < p->phi_out_bins; k++) {
				int c = subsurface_mc_cell(p, a, j, k);
				double f = t ? t->brdf[c] : f_alt[c], d = f - ref->brdf[c];
				double w = bin_proj(p, j);

				num += d * d * w;
				den += ref->brdf[c] * ref->brdf[c] * w;
				if (t)
					se += t->brdf_stderr[c] * t->brdf_stderr[c] * w;
			}
	if (own)
		*own = sqrt(se / den);
	return sqrt(num / den);
}

/* The layered model binned like the table (what a renderer's table of it costs): median of 5. */
static double eval_time(const struct blur_layered_params *b, const struct subsurface_mc_params *p,
			double *binned)
{
	double t[5];

	for (int r = 0; r < 5; r++) {
		double t0 = bench_now_s();

		blur_layered_fill_table(b, p, 2, binned);
		t[r] = bench_now_s() - t0;
	}
	return bench_median(t, 5);
}

/* One blur chart: layout p (rows, bins), reference of n_ref paths per row, MC points up to
 * n_max. Files blur<tag>_{mc,layered_default,layered_fit,pareto}.dat. */
static int blur_chart(const struct subsurface_mc_params *layout, const char *tag,
		      uint64_t n_ref, uint64_t n_max)
{
	static const int layer_counts[] = { 1, 2, 4, 6, 12 };
	enum { NL = sizeof(layer_counts) / sizeof(layer_counts[0]) };
	struct subsurface_mc_params p = *layout;
	struct subsurface_mc_table ref, fit_table;
	enum subsurface_mc_source src;
	struct point pts[64];
	int np = 0, store_err;
	double t0, ref_s, ref_own, fit_table_s;
	char name[64];
	FILE *f;
	size_t cells = (size_t)p.theta_in_count * p.theta_out_bins * p.phi_out_bins;
	double *binned = malloc(sizeof(double) * cells);

	if (!binned)
		return -ENOMEM;
	/* the converged reference: its own seed, cached */
	p.samples = n_ref;
	p.seed = 0x5eedull;
	t0 = bench_now_s();
	{
		int err = subsurface_mc_table_get(&p, cache_dir, &ref, &src, &store_err);

		if (err) {
			fprintf(stderr, "chart: the blur reference: %s\n", strerror(-err));
			return -1;
		}
	}
	ref_s = bench_now_s() - t0;
	{
		/* its own noise: the floor under which no point can be measured */
		double num = 0, den = 0;

		for (int a = 0; a < p.theta_in_count; a++)
			for (int j = 0; j < p.theta_out_bins; j++)
				for (int k = 0; k < p.phi_out_bins; k++) {
					int c = subsurface_mc_cell(&p, a, j, k);

					num += ref.brdf_stderr[c] * ref.brdf_stderr[c] * bin_proj(&p, j);
					den += ref.brdf[c] * ref.brdf[c] * bin_proj(&p, j);
				}
		ref_own = sqrt(num / den);
	}
	printf("\nblur %s: %d periods, sigma %.2f, %d theta_in row%s, %d x %d bins; reference "
	       "%.3g paths/row (%s, %.1f s), its own relative L2 noise %.4f\n", tag, p.periods,
	       p.sigma, p.theta_in_count, p.theta_in_count > 1 ? "s" : "", p.theta_out_bins,
	       p.phi_out_bins, (double)n_ref, src == SUBSURFACE_MC_LOADED ? "cached" : "built",
	       ref_s, ref_own);
	snprintf(name, sizeof(name), "blur%s_ref.dat", tag);
	f = open_dat(name, "reference: paths_per_row own_relative_l2_noise build_s");
	fprintf(f, "%.6g %.6g %.6g\n", (double)n_ref, ref_own, ref_s);
	fclose(f);

	printf("  %-34s %12s %12s %12s\n", "configuration", "build s", "rel L2 err",
	       "own stderr");
	snprintf(name, sizeof(name), "blur%s_mc.dat", tag);
	f = open_dat(name, "Monte Carlo: paths_per_row build_s rel_l2_err own_stderr_rel_l2");
	for (int i = 0; i < 8; i++) {
		static const double ns_list[8] = { 1e3, 3e3, 1e4, 3e4, 1e5, 3e5, 1e6, 3e6 };
		struct subsurface_mc_table t;
		uint64_t ns = (uint64_t)ns_list[i];
		double dt, err = NAN, own = NAN, times[3];

		if (ns > n_max)
			break;
		p.samples = ns;
		/* build time: the median of 3 builds when one takes under a second */
		for (int r = 0; r < 3; r++) {
			p.seed = 1 + ns + r;
			t0 = bench_now_s();
			int e = subsurface_mc_build(&p, &t);

			if (e) {
				fprintf(stderr, "chart: MC %.3g paths: %s\n", (double)ns,
					strerror(-e));
				return -1;
			}
			times[r] = bench_now_s() - t0;
			if (r == 0) {
				err = rel_l2(&t, &ref, NULL, &own);
				if (times[0] >= 1) {
					times[1] = times[2] = times[0];
					r = 3;
				}
			}
			subsurface_mc_table_free(&t);
		}
		dt = bench_median(times, 3);
		fprintf(f, "%.6g %.6g %.6g %.6g\n", (double)ns, dt, err, own);
		printf("  MC %-31.3g %12.4f %12.4f %12.4f\n", (double)ns, dt, err, own);
		pts[np].t = dt;
		pts[np].err = err;
		snprintf(pts[np].label, sizeof(pts[np].label), "MC %.0e", (double)ns);
		np++;
	}
	fclose(f);

	/* the layered model: default parameters, then fitted to an independent 10^5-path table
	 * (its build and the fit count as build time) */
	p.samples = 100000;
	p.seed = 7;
	t0 = bench_now_s();
	if (subsurface_mc_build(&p, &fit_table))
		return -1;
	fit_table_s = bench_now_s() - t0;
	snprintf(name, sizeof(name), "blur%s_layered_default.dat", tag);
	f = open_dat(name, "layered, default parameters: layers eval_s rel_l2_err");
	{
		FILE *ff;

		snprintf(name, sizeof(name), "blur%s_layered_fit.dat", tag);
		ff = open_dat(name, "layered, fitted to a 1e5-path MC table: layers build_s "
			      "rel_l2_err fit_s mc_table_s growth decay strength m");
		for (int i = 0; i < NL; i++) {
			struct render_blur b;
			struct blur_layered_params start;
			struct blur_layered_fit_options o;
			struct blur_layered_fit_result r, rf;
			double eval_s, fit_s, err;

			render_blur_default(&b);
			b.layers = layer_counts[i];
			blur_layered_from_render(&b, sqrt(2) * p.sigma, &start);
			eval_s = eval_time(&start, &p, binned);
			err = rel_l2(NULL, &ref, binned, NULL);
			/* the same measure as blur_layered_residual (a cross-check) */
			if (blur_layered_residual(&start, &ref, 2, &r))
				return -1;
			if (fabs(r.residual_all - err) > 1e-9 * err)
				fprintf(stderr, "chart: residual mismatch %g vs %g\n",
					r.residual_all, err);
			fprintf(f, "%d %.6g %.6g\n", b.layers, eval_s, err);
			printf("  layered %2d, default %-18s %12.4f %12.4f %12s\n", b.layers, "",
			       eval_s, err, "-");
			pts[np].t = eval_s;
			pts[np].err = err;
			snprintf(pts[np].label, sizeof(pts[np].label), "L%d", b.layers);
			np++;

			blur_layered_fit_options_default(&o);
			o.fit_m = 1;
			t0 = bench_now_s();
			if (blur_layered_fit(&fit_table, &start, &o, &rf))
				return -1;
			fit_s = bench_now_s() - t0;
			eval_s = eval_time(&rf.params, &p, binned);
			err = rel_l2(NULL, &ref, binned, NULL);
			fprintf(ff, "%d %.6g %.6g %.6g %.6g %.6g %.6g %.6g %.6g\n", b.layers,
				fit_table_s + fit_s + eval_s, err, fit_s, fit_table_s,
				rf.params.growth, rf.params.decay, rf.params.strength, rf.params.m);
			printf("  layered %2d, fitted (fit %.2f s)%*s %12.4f %12.4f %12s\n", b.layers,
			       fit_s, fit_s >= 10 ? 4 : 5, "", fit_table_s + fit_s + eval_s, err,
			       "-");
			pts[np].t = fit_table_s + fit_s + eval_s;
			pts[np].err = err;
			snprintf(pts[np].label, sizeof(pts[np].label), "L%d fit", b.layers);
			np++;
		}
		fclose(ff);
	}
	fclose(f);
	snprintf(name, sizeof(name), "blur%s_pareto.dat", tag);
	{
		int k = write_pareto(pts, np, name);

		printf("  Pareto front (%d points):", k);
		for (int i = 0, shown = 0; i < np && shown < k; i++) {
			double best = INFINITY;

			for (int j = 0; j < i; j++)
				best = fmin(best, pts[j].err);
			if (pts[i].err < best) {
				printf(" %s", pts[i].label);
				shown++;
			}
		}
		printf("\n");
	}
	subsurface_mc_table_free(&fit_table);
	subsurface_mc_table_free(&ref);
	free(binned);
	return 0;
}

static int blur_charts(void)
{
	struct subsurface_mc_params p;

	subsurface_mc_params_default(&p); /* 10 periods, σ 0.1, 40 × 24 bins */
	p.theta_in_count = 1;
	p.theta_in_deg[0] = 30;
	if (blur_chart(&p, "30", quick ? 4000000 : 32000000, quick ? 300000 : 3000000))
		return -1;
	subsurface_mc_params_default(&p); /* θ_in = 0, 10, .., 80° */
	return blur_chart(&p, "all", quick ? 1000000 : 8000000, quick ? 100000 : 1000000);
}

/* ---- the whole pearl ----
 *
 * Every point is a struct render_quality set up, rendered and measured by core/render_quality
 * (render_quality_prepare, _render, _error, _exposure) against render_quality_reference: the
 * same converged reference, pixels, exposure and ΔE2000 statistics the --tolerance search
 * uses, so the search's choices (render_quality_ladder_measure + render_quality_pick on this
 * scene, run here) sit on the same axes as every other point. The tolerance bounds both the
 * mean and the p95, so the fronts are drawn on max(mean, p95). */

#define FRAMES 11
#define SIZE 512

static const double tolerances[] = { 0.5, 1, 2, 5 };
enum { N_TOL = sizeof(tolerances) / sizeof(tolerances[0]) };

/* Cold build times, remembered across runs in <out>/cache/build-times.txt: a table loaded
 * from the cache reports the time it took when it was built (the last entry for its key). */
static int recall_time(const char *key, double *t)
{
	char path[600], k[256];
	double v;
	int found = 0;
	FILE *f;

	snprintf(path, sizeof(path), "%s/build-times.txt", cache_dir);
	if (!(f = fopen(path, "r")))
		return 0;
	while (fscanf(f, "%255s %lf", k, &v) == 2)
		if (!strcmp(k, key)) {
			*t = v;
			found = 1;
		}
	fclose(f);
	return found;
}

static double record_time(const char *key, double t)
{
	char path[600];
	FILE *f;

	snprintf(path, sizeof(path), "%s/build-times.txt", cache_dir);
	if ((f = fopen(path, "a"))) {
		fprintf(f, "%s %.6g\n", key, t);
		fclose(f);
	}
	return t;
}

static void scene_base(struct render_scene *scene, struct nacre *nacre)
{
	static const double lights[4][2] = { { 45, 30 }, { 135, 45 }, { 225, 60 }, { 315, 20 } };

	render_scene_default(scene);
	nacre_default(nacre);
	pearl_preset_apply("akoya-rose", scene, nacre);
	scene->camera.width = scene->camera.height = SIZE;
	scene->light_count = 4;
	for (int i = 0; i < 4; i++) {
		scene->lights[i].az_deg = lights[i][0];
		scene->lights[i].el_deg = lights[i][1];
		scene->lights[i].power = 0.5;
	}
}

struct measured {
	double ms;                     /* per frame at the supersampled size, fastest of FRAMES */
	double tables_s, mc_s, fit_s;  /* cold builds (0 for what q does not use) */
	double cost_s;                 /* measured: tables + MC + fit + one frame */
	double predicted_s;            /* render_quality_cost */
	struct render_quality_error e; /* against the reference (0 for the reference) */
};

/* The fastest of FRAMES composites (after a warm-up; the least disturbed by other jobs on
 * the machine) at the setup's supersampled size: what render_quality_render renders before
 * its box filter. */
static int frame_ms(const struct render_quality_setup *s, double *ms)
{
	struct render_scene sc = s->scene;
	struct render_context *ctx;
	struct render_output out;
	double t[FRAMES];

	sc.camera.width *= s->quality.supersample;
	sc.camera.height *= s->quality.supersample;
	if (render_prepare(&sc, &ctx))
		return -1;
	if (render_output_init_composite(&out, &sc)) {
		render_context_free(ctx);
		return -1;
	}
	render_components(ctx, &out);
	for (int f = 0; f < FRAMES; f++) {
		double t0 = bench_now_s();

		render_components(ctx, &out);
		t[f] = bench_now_s() - t0;
	}
	bench_median(t, FRAMES); /* sorts */
	*ms = 1e3 * t[0];
	render_output_free(&out);
	render_context_free(ctx);
	return 0;
}

/* Time the cold builds q needs (through render_quality's own spec and MC parameters, so the
 * tables are exactly those render_quality_prepare then loads), time a frame, render the
 * composite and measure it against ref (NULL: img is the reference). */
static int measure(const struct render_quality *q, const struct nacre *nacre,
		   const struct render_scene *scene, const struct image *ref, double exposure,
		   struct measured *m, struct image *img)
{
	static struct render_quality_setup s;
	struct nacre modelled;
	struct nacre_table_spec spec;
	struct nacre_tables tables;
	enum nacre_tables_source ns;
	char key[256];
	int store_err;
	double t0;

	memset(m, 0, sizeof(*m));
	/* each table: built here (timed), or loaded with its remembered build time, or (built by
	 * the search, which does not time) loaded and built once more uncached to time it */
	if (render_quality_table_spec(q, nacre, &modelled, &spec))
		return -1;
	snprintf(key, sizeof(key), "nacre-%g-%d-%d-%d-%d-%llu", q->wavelength_step_nm,
		 q->table_angles, modelled.periods, q->disorder_samples, (int)spec.mode,
		 (unsigned long long)spec.seed);
	t0 = bench_now_s();
	if (nacre_tables_get(&modelled, &spec, cache_dir, &tables, &ns, &store_err))
		return -1;
	m->tables_s = bench_now_s() - t0;
	nacre_tables_free(&tables);
	if (ns != NACRE_TABLES_LOADED) {
		record_time(key, m->tables_s);
	} else if (!recall_time(key, &m->tables_s)) {
		t0 = bench_now_s();
		if (nacre_tables_build(&modelled, &spec, &tables))
			return -1;
		m->tables_s = record_time(key, bench_now_s() - t0);
		nacre_tables_free(&tables);
	}
	if (render_quality_uses_mc(q)) {
		struct subsurface_mc_params p;
		struct subsurface_mc_table t;
		enum subsurface_mc_source ms;

		render_quality_mc_params(q, nacre, scene, &p);
		snprintf(key, sizeof(key), "mc-%llu-%llu", (unsigned long long)p.samples,
			 (unsigned long long)p.seed);
		t0 = bench_now_s();
		if (subsurface_mc_table_get(&p, cache_dir, &t, &ms, &store_err))
			return -1;
		m->mc_s = bench_now_s() - t0;
		if (ms != SUBSURFACE_MC_LOADED) {
			record_time(key, m->mc_s);
		} else if (!recall_time(key, &m->mc_s)) {
			struct subsurface_mc_table u;

			t0 = bench_now_s();
			if (subsurface_mc_build(&p, &u))
				return -1;
			m->mc_s = record_time(key, bench_now_s() - t0);
			subsurface_mc_table_free(&u);
		}
		if (q->blur == BLUR_METHOD_LAYERED && q->blur_fitted) {
			struct render_blur b = scene->blur;
			int built;

			snprintf(key, sizeof(key), "fit-%d-%llu", q->blur_layers,
				 (unsigned long long)q->mc_samples);
			t0 = bench_now_s();
			if (render_quality_fit_layered(&t, scene, q->blur_layers, cache_dir, &b,
						       &built))
				return -1;
			m->fit_s = bench_now_s() - t0;
			if (built) {
				record_time(key, m->fit_s);
			} else if (!recall_time(key, &m->fit_s)) {
				t0 = bench_now_s();
				if (render_quality_fit_layered(&t, scene, q->blur_layers, NULL, &b,
							       &built))
					return -1;
				m->fit_s = record_time(key, bench_now_s() - t0);
			}
		}
		subsurface_mc_table_free(&t);
	}
	/* everything is cached now */
	if (render_quality_prepare(q, nacre, scene, cache_dir, &s))
		return -1;
	if (frame_ms(&s, &m->ms) || render_quality_render(&s, img)) {
		render_quality_setup_free(&s);
		return -1;
	}
	render_quality_setup_free(&s);
	if (ref && render_quality_error(img, ref, exposure, &m->e))
		return -1;
	m->cost_s = m->tables_s + m->mc_s + m->fit_s + 1e-3 * m->ms;
	m->predicted_s = render_quality_cost(q, nacre, scene);
	return 0;
}

struct config {
	const char *knob;
	char label[48];
	struct render_quality q;
	double tol; /* a --tolerance choice: its tolerance; else 0 */
	struct measured m;
};

static int add(struct config *c, int n, const char *knob, const struct render_quality *q,
	       const char *fmt, double v)
{
	c[n].knob = knob;
	c[n].q = *q;
	c[n].tol = 0;
	snprintf(c[n].label, sizeof(c[n].label), fmt, v);
	return n + 1;
}

static double worst(const struct measured *m)
{
	return fmax(m->e.mean, m->e.p95);
}

/* One line of the quality's knobs, for the summary and the .dat files. */
static void describe(const struct render_quality *q, const struct nacre *nacre, char *buf,
		     size_t len)
{
	char blur[40];

	if (q->blur == BLUR_METHOD_OFF)
		snprintf(blur, sizeof(blur), "no blur");
	else if (q->blur == BLUR_METHOD_MC)
		snprintf(blur, sizeof(blur), "MC %.3g", (double)q->mc_samples);
	else
		snprintf(blur, sizeof(blur), "layered %d%s", q->blur_layers,
			 q->blur_fitted ? " fitted" : "");
	snprintf(buf, len, "%g nm/%d ang/%d per/%d smp/%s/%s/%s%s%s/%dx%d",
		 q->wavelength_step_nm, q->table_angles,
		 q->periods > 0 && q->periods < nacre->periods ? q->periods : nacre->periods,
		 q->disorder_samples, interference_mode_name(q->interference), blur,
		 q->texture ? "tex" : "mean tex", q->coherent_tint ? "" : "/untinted",
		 q->antialias ? "" : "/hard edge", q->supersample, q->supersample);
}

static int render_chart(void)
{
	static struct config cf[80];
	static const double steps[] = { 2, 10, 20, 40 };
	static const int angles[] = { 12, 23, 91 }, periods[] = { 50, 125, 250, 500 };
	static const int samples[] = { 1, 4, 8, 16, 64, 128 }, layers[] = { 1, 2, 4, 12 };
	static const double mcs[] = { 1e3, 1e4, 1e5, 1e6 };
	static struct render_quality_ladder ld;
	struct render_quality d, q, ref_q;
	struct render_quality_choice ch[N_TOL];
	struct render_scene scene;
	struct nacre nacre;
	struct measured ref_m;
	struct image ref = { 0 };
	struct point pts_ms[80], pts_cost[80], pts_mean[80], pts_pred[80];
	double exposure, t0;
	char path[600], desc[160];
	FILE *f, *explain;
	int n = 0;

	scene_base(&scene, &nacre);
	render_quality_default(&d);
	render_quality_reference(&ref_q);
	n = add(cf, n, "default", &d, "default", 0);
	for (size_t i = 0; i < sizeof(steps) / sizeof(*steps); i++) {
		q = d;
		q.wavelength_step_nm = steps[i];
		n = add(cf, n, "wavelength", &q, "%g nm", steps[i]);
	}
	for (size_t i = 0; i < sizeof(angles) / sizeof(*angles); i++) {
		q = d;
		q.table_angles = angles[i];
		n = add(cf, n, "angles", &q, "%g angles", angles[i]);
	}
	for (size_t i = 0; i < sizeof(periods) / sizeof(*periods); i++) {
		q = d;
		q.periods = periods[i];
		n = add(cf, n, "periods", &q, "%g periods", periods[i]);
	}
	for (size_t i = 0; i < sizeof(samples) / sizeof(*samples); i++) {
		q = d;
		q.disorder_samples = samples[i];
		n = add(cf, n, "disorder", &q, "%g disorder", samples[i]);
	}
	q = d;
	q.interference = INTERFERENCE_COHERENT;
	n = add(cf, n, "interference", &q, "coherent", 0);
	q.interference = INTERFERENCE_INCOHERENT;
	n = add(cf, n, "interference", &q, "incoherent", 0);
	for (size_t i = 0; i < sizeof(layers) / sizeof(*layers); i++) {
		q = d;
		q.blur_layers = layers[i];
		n = add(cf, n, "blur", &q, "layered %g", layers[i]);
	}
	for (int l = 3; l <= 6; l += 3) {
		/* as the search's ladder: fitted to an MC table of the reference's paths / 20 */
		q = d;
		q.blur_fitted = 1;
		q.blur_layers = l;
		q.mc_samples = ref_q.mc_samples / 20;
		n = add(cf, n, "blur", &q, "layered %g fitted", l);
	}
	for (size_t i = 0; i < sizeof(mcs) / sizeof(*mcs); i++) {
		q = d;
		q.blur = BLUR_METHOD_MC;
		q.mc_samples = (uint64_t)mcs[i];
		n = add(cf, n, "blur", &q, "MC %.0e", mcs[i]);
	}
	q = d;
	q.blur = BLUR_METHOD_OFF;
	n = add(cf, n, "blur", &q, "blur off", 0);
	q = d;
	q.antialias = 0;
	n = add(cf, n, "antialias", &q, "no AA", 0);
	q = d;
	q.texture = 0;
	n = add(cf, n, "texture", &q, "mean texture", 0);
	q = d;
	q.coherent_tint = 0;
	n = add(cf, n, "tint", &q, "untinted", 0);
	for (int ss = 2; ss <= 4; ss += 2) {
		q = d;
		q.supersample = ss;
		n = add(cf, n, "supersample", &q, "%gx supersampled", ss);
	}
	/* combined cheap settings */
	q = d;
	q.wavelength_step_nm = 10;
	q.table_angles = 23;
	q.disorder_samples = 8;
	n = add(cf, n, "combined", &q, "10nm/23/8", 0);
	q.periods = 250;
	q.blur_layers = 2;
	n = add(cf, n, "combined", &q, "10nm/23/8/250/L2", 0);
	q.wavelength_step_nm = 20;
	q.texture = 0;
	q.blur = BLUR_METHOD_OFF;
	n = add(cf, n, "combined", &q, "20nm/23/8/250/noblur/notex", 0);

	/* the reference */
	if (measure(&ref_q, &nacre, &scene, NULL, 1, &ref_m, &ref))
		return -1;
	exposure = render_quality_exposure(&ref);
	describe(&ref_q, &nacre, desc, sizeof(desc));
	printf("\nrender: akoya-rose, 4 lights, %d x %d (the pearl %.0f px), %d threads; reference "
	       "(render_quality_reference) %s: %.1f ms/frame, tables %.1f s + MC %.1f s cold, "
	       "predicted %.1f s; errors at exposure %.3f\n", SIZE, SIZE,
	       render_quality_pearl_px(&scene), omp_get_max_threads(), desc, ref_m.ms,
	       ref_m.tables_s, ref_m.mc_s, ref_m.predicted_s, exposure);
	f = open_dat("render_ref.dat", "reference: ms_per_frame tables_s mc_s cost_s predicted_s");
	fprintf(f, "%.6g %.6g %.6g %.6g %.6g\n", ref_m.ms, ref_m.tables_s, ref_m.mc_s,
		ref_m.cost_s, ref_m.predicted_s);
	fclose(f);

	/* the --tolerance search on this scene, as `pearlrig render --tolerance` runs it */
	snprintf(path, sizeof(path), "%s/tolerance-explain.txt", out_dir);
	explain = fopen(path, "w");
	t0 = bench_now_s();
	if (render_quality_ladder_measure(&nacre, &scene, &ref_q, cache_dir, explain, &ld))
		return -1;
	printf("  tolerance search: ladder measured in %.1f s (the --explain output is in %s)\n",
	       bench_now_s() - t0, path);
	for (int t = 0; t < N_TOL; t++) {
		t0 = bench_now_s();
		if (render_quality_pick(&ld, tolerances[t], &nacre, &scene, cache_dir, 1, explain,
					&ch[t]))
			return -1;
		describe(&ch[t].quality, &nacre, desc, sizeof(desc));
		printf("  tolerance %g: %s; verified at %dx%d: mean %.3f p95 %.3f (%d renders "
		       "before); picked in %.1f s\n", tolerances[t], desc, ld.verify_width, ld.verify_height,
		       ch[t].measured_mean, ch[t].measured_p95, ch[t].steps, bench_now_s() - t0);
		n = add(cf, n, "choice", &ch[t].quality, "tol %g", tolerances[t]);
		cf[n - 1].tol = tolerances[t];
	}
	if (explain)
		fclose(explain);

	f = open_dat("render.dat", "knob label ms_per_frame mean_dE p95_dE tables_s mc_s fit_s "
		     "cost_s predicted_s tolerance");
	printf("  %-28s %9s %8s %8s %9s %7s %6s %9s %9s\n", "configuration", "ms/frame",
	       "mean dE", "p95 dE", "tables s", "MC s", "fit s", "cost s", "predicted");
	for (int i = 0; i < n; i++) {
		struct measured *m = &cf[i].m;
		struct image img = { 0 };

		if (measure(&cf[i].q, &nacre, &scene, &ref, exposure, m, &img)) {
			fprintf(stderr, "chart: %s failed\n", cf[i].label);
			return -1;
		}
		image_free(&img);
		fprintf(f, "%s \"%s\" %.6g %.6g %.6g %.6g %.6g %.6g %.6g %.6g %g\n", cf[i].knob,
			cf[i].label, m->ms, m->e.mean, m->e.p95, m->tables_s, m->mc_s, m->fit_s,
			m->cost_s, m->predicted_s, cf[i].tol);
		printf("  %-28s %9.2f %8.3f %8.3f %9.2f %7.2f %6.2f %9.2f %9.2f\n", cf[i].label,
		       m->ms, m->e.mean, m->e.p95, m->tables_s, m->mc_s, m->fit_s, m->cost_s,
		       m->predicted_s);
		pts_ms[i].t = m->ms;
		pts_ms[i].err = worst(m);
		pts_cost[i].t = m->cost_s;
		pts_cost[i].err = worst(m);
		pts_mean[i].t = m->cost_s;
		pts_mean[i].err = m->e.mean;
		pts_pred[i].t = m->predicted_s;
		pts_pred[i].err = worst(m);
		snprintf(pts_ms[i].label, sizeof(pts_ms[i].label), "%s", cf[i].label);
		snprintf(pts_cost[i].label, sizeof(pts_cost[i].label), "%s", cf[i].label);
		snprintf(pts_mean[i].label, sizeof(pts_mean[i].label), "%s", cf[i].label);
		snprintf(pts_pred[i].label, sizeof(pts_pred[i].label), "%s", cf[i].label);
	}
	fclose(f);

	/* the choices against the other points: met against the reference at full size, and
	 * the cheapest other point that also meets the tolerance, by predicted and by measured
	 * cost */
	f = open_dat("render_choice.dat", "tolerance ms_per_frame cost_s worst_dE mean_dE p95_dE "
		     "met predicted_s cheapest_other_predicted_s cheapest_other_cost_s "
		     "verified_mean verified_p95 \"knobs\"");
	printf("  the choices at %dx%d against the reference (met: mean and p95 within the "
	       "tolerance), and the cheapest other chart point that also meets it:\n", SIZE,
	       SIZE);
	for (int i = 0, t = 0; i < n; i++) {
		const struct config *c = &cf[i], *bp = NULL, *bm = NULL;

		if (c->tol <= 0)
			continue;
		for (int j = 0; j < n; j++) {
			if (cf[j].tol > 0 || worst(&cf[j].m) > c->tol)
				continue;
			if (!bp || cf[j].m.predicted_s < bp->m.predicted_s)
				bp = &cf[j];
			if (!bm || cf[j].m.cost_s < bm->m.cost_s)
				bm = &cf[j];
		}
		describe(&c->q, &nacre, desc, sizeof(desc));
		fprintf(f, "%g %.6g %.6g %.6g %.6g %.6g %d %.6g %.6g %.6g %.6g %.6g \"%s\"\n",
			c->tol, c->m.ms, c->m.cost_s, worst(&c->m), c->m.e.mean, c->m.e.p95,
			worst(&c->m) <= c->tol, c->m.predicted_s, bp ? bp->m.predicted_s : NAN,
			bm ? bm->m.cost_s : NAN, ch[t].measured_mean, ch[t].measured_p95, desc);
		printf("    tol %-4g mean %.3f p95 %.3f %s; predicted %.2f s, measured %.2f s; "
		       "cheapest other within it: %s by prediction (%.2f s), %s measured "
		       "(%.2f s)\n", c->tol, c->m.e.mean, c->m.e.p95,
		       worst(&c->m) <= c->tol ? "met" : "NOT MET", c->m.predicted_s, c->m.cost_s,
		       bp ? bp->label : "none", bp ? bp->m.predicted_s : NAN,
		       bm ? bm->label : "none", bm ? bm->m.cost_s : NAN);
		t++;
	}
	fclose(f);
	printf("  Pareto front of max(mean, p95): %d points against frame time, %d against "
	       "predicted cost, %d against measured cost; of the mean against measured cost: %d\n",
	       write_pareto(pts_ms, n, "render_pareto_ms.dat"),
	       write_pareto(pts_pred, n, "render_pareto_predicted.dat"),
	       write_pareto(pts_cost, n, "render_pareto_cost.dat"),
	       write_pareto(pts_mean, n, "render_pareto_mean.dat"));
	image_free(&ref);
	return 0;
}

int main(int argc, char **argv)
{
	int do_blur = 1, do_render = 1;

	for (int i = 1; i < argc; i++) {
		if (!strcmp(argv[i], "--out") && i + 1 < argc)
			out_dir = argv[++i];
		else if (!strcmp(argv[i], "--blur-only"))
			do_render = 0;
		else if (!strcmp(argv[i], "--render-only"))
			do_blur = 0;
		else if (!strcmp(argv[i], "--quick"))
			quick = 1;
		else {
			fprintf(stderr, "usage: chart [--out DIR] [--blur-only | --render-only] "
				"[--quick]\n");
			return 2;
		}
	}
	setvbuf(stdout, NULL, _IOLBF, 0);
	mkdir(out_dir, 0777);
	snprintf(cache_dir, sizeof(cache_dir), "%s/cache", out_dir);
	mkdir(cache_dir, 0777);
	printf("speed-accuracy chart: %d threads, data in %s\n", omp_get_max_threads(), out_dir);
	if (do_blur && blur_charts())
		return 1;
	if (do_render && render_chart())
		return 1;
	return 0;
}
