/* The speed–accuracy charts of issue 4: measures every configuration, writes the data that
 * tools/chart.gp draws to <out>/NAME.dat (default build/chart) and prints a summary table.
 *
 *   blur:   relative L2 error of the BRDF (blur_layered_residual's projected-solid-angle
 *           measure) against a converged Monte Carlo table, against build time;
 *   render: mean and 95th-percentile ΔE2000 over the pearl's pixels against the converged
 *           reference render, against ms per 512² frame (tables prepared; their build time is
 *           a second column).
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
	if (subsurface_mc_table_get(&p, cache_dir, &ref, &src, &store_err))
		return -1;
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
			if (subsurface_mc_build(&p, &t))
				return -1;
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
 * Written before core/render_quality.c existed: this sets every knob of struct render_quality
 * itself through the lower-level API — nacre_table_spec (grid, angles, samples, mode),
 * nacre.periods, render_blur (layers, the MC table: 10 periods, σ = m/√2, θ_in 0..80°), the
 * mask and RENDER_FLAG_HARD_EDGE / RENDER_FLAG_UNTINTED_HIGHLIGHT; texture off zeroes grain
 * and blemishes. The reference is quality_reference below (no supersampling; its tables and
 * MC table drawn with seed 2, the points' with seed 1). Moving to render_quality_prepare /
 * _render / _error is left to do (docs/model.md, "Speed and accuracy"). */

#define FRAMES 11
#define SIZE 512

static void quality_default(struct render_quality *q)
{
	memset(q, 0, sizeof(*q));
	q->wavelength_step_nm = 5;
	q->table_angles = 46;
	q->periods = 1000;
	q->disorder_samples = 32;
	q->interference = INTERFERENCE_PARTIAL;
	q->blur = BLUR_METHOD_LAYERED;
	q->blur_layers = 6;
	q->mc_samples = 100000;
	q->antialias = 1;
	q->texture = 1;
	q->coherent_tint = 1;
}

static void quality_reference(struct render_quality *q)
{
	quality_default(q);
	q->wavelength_step_nm = 2;
	q->table_angles = 91;
	q->disorder_samples = 128;
	q->blur = BLUR_METHOD_MC;
	q->mc_samples = 1000000;
}

struct resources {
	struct nacre_tables tables;
	struct subsurface_mc_table mc;
	int have_mc;
	double tables_s, mc_s; /* cold build times */
};

/* Cold build times of cached tables, remembered across runs in <out>/cache/build-times.txt
 * (a table loaded from the cache reports the time it took when it was built). */
static double remembered_time(const char *key, double measured, int built)
{
	char path[600], k[256];
	double t;
	FILE *f;

	snprintf(path, sizeof(path), "%s/build-times.txt", cache_dir);
	if (!built && (f = fopen(path, "r"))) {
		while (fscanf(f, "%255s %lf", k, &t) == 2)
			if (!strcmp(k, key)) {
				fclose(f);
				return t;
			}
		fclose(f);
	}
	if ((f = fopen(path, "a"))) {
		fprintf(f, "%s %.6g\n", key, measured);
		fclose(f);
	}
	return measured;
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

/* The scene and its tables at quality q (tables from the cache when there; seed: disorder and
 * MC seeds, so the reference draws independently of the points). */
static int setup_at(const struct render_quality *q, uint64_t seed, struct render_scene *scene,
		    struct resources *r)
{
	struct nacre nacre;
	struct nacre_table_spec spec;
	enum nacre_tables_source ns;
	enum subsurface_mc_source ms;
	char key[256];
	int store_err;
	double t0;

	memset(r, 0, sizeof(*r));
	scene_base(scene, &nacre);
	nacre.periods = q->periods < nacre.periods ? q->periods : nacre.periods;
	nacre_table_spec_default(&spec);
	wavelength_grid_init(&spec.grid, 380, 780, q->wavelength_step_nm);
	spec.angle_count = q->table_angles;
	spec.samples = q->disorder_samples;
	spec.seed = seed;
	spec.mode = q->interference == INTERFERENCE_COHERENT ? NACRE_TABLE_COHERENT :
		    q->interference == INTERFERENCE_INCOHERENT ? NACRE_TABLE_INCOHERENT :
		    NACRE_TABLE_PARTIAL;
	t0 = bench_now_s();
	if (nacre_tables_get(&nacre, &spec, cache_dir, &r->tables, &ns, &store_err))
		return -1;
	snprintf(key, sizeof(key), "nacre-%g-%d-%d-%d-%d-%llu", q->wavelength_step_nm,
		 q->table_angles, nacre.periods, q->disorder_samples, (int)spec.mode,
		 (unsigned long long)seed);
	r->tables_s = remembered_time(key, bench_now_s() - t0, ns != NACRE_TABLES_LOADED);
	scene->pearl.tables = &r->tables;

	scene->blur.mc_table = NULL;
	scene->blur.layers = q->blur_layers;
	if (q->blur == BLUR_METHOD_OFF)
		scene->mask &= ~RENDER_MASK(RENDER_BLUR);
	if (q->blur == BLUR_METHOD_MC) {
		struct subsurface_mc_params p;

		subsurface_mc_params_default(&p); /* 10 periods, θ_in 0..80°, 40 × 24 bins */
		p.sigma = scene->pearl.roughness_m / sqrt(2);
		p.samples = q->mc_samples;
		p.seed = seed;
		t0 = bench_now_s();
		if (subsurface_mc_table_get(&p, cache_dir, &r->mc, &ms, &store_err))
			return -1;
		snprintf(key, sizeof(key), "mc-%llu-%llu", (unsigned long long)q->mc_samples,
			 (unsigned long long)seed);
		r->mc_s = remembered_time(key, bench_now_s() - t0, ms != SUBSURFACE_MC_LOADED);
		r->have_mc = 1;
		scene->blur.model = RENDER_BLUR_MONTE_CARLO_TABLE;
		scene->blur.mc_table = &r->mc;
	}
	if (!q->texture) {
		scene->pearl.grain_strength = 0;
		scene->pearl.grain_sheen = 0;
		scene->pearl.blemish_density_per_mm2 = 0;
		scene->mask &= ~RENDER_MASK(RENDER_TEXTURE);
	}
	if (!q->antialias)
		scene->flags |= RENDER_FLAG_HARD_EDGE;
	if (!q->coherent_tint)
		scene->flags |= RENDER_FLAG_UNTINTED_HIGHLIGHT;
	return 0;
}

static void resources_free(struct resources *r)
{
	nacre_tables_free(&r->tables);
	if (r->have_mc)
		subsurface_mc_table_free(&r->mc);
}

/* Render; the median ms of FRAMES frames (after a warm-up); the composite over black as Lab
 * (exposure 1) into lab[SIZE²·3], the coverage into alpha. */
static int render_at(const struct render_scene *scene, double *ms, float *lab, float *alpha)
{
	struct render_context *ctx;
	struct render_output out;
	double t[FRAMES], white[3];

	if (render_prepare(scene, &ctx))
		return -1;
	if (render_output_init(&out, scene)) {
		render_context_free(ctx);
		return -1;
	}
	render_components(ctx, &out);
	for (int f = 0; f < FRAMES; f++) {
		double t0 = bench_now_s();

		render_components(ctx, &out);
		t[f] = bench_now_s() - t0;
	}
	*ms = 1e3 * bench_median(t, FRAMES);
	colour_d65_white_xyz(white);
	for (int i = 0; i < SIZE * SIZE; i++) {
		const float *px = out.composite.pixels + 4 * (size_t)i;
		double rgb[3] = { px[0] * px[3], px[1] * px[3], px[2] * px[3] }, xyz[3], l[3];

		colour_srgb_linear_to_xyz(rgb, xyz);
		colour_xyz_to_lab(xyz, white, l);
		for (int c = 0; c < 3; c++)
			lab[3 * i + c] = (float)l[c];
		alpha[i] = px[3];
	}
	render_output_free(&out);
	render_context_free(ctx);
	return 0;
}

/* Mean and 95th percentile ΔE2000 over the pixels either image covers. */
static void delta_e(const float *lab, const float *alpha, const float *ref_lab,
		    const float *ref_alpha, double *mean, double *p95)
{
	double *d = malloc(sizeof(double) * SIZE * SIZE), sum = 0;
	int n = 0;

	if (!d) {
		*mean = *p95 = NAN;
		return;
	}
	for (int i = 0; i < SIZE * SIZE; i++)
		if (alpha[i] > 0 || ref_alpha[i] > 0) {
			double a[3] = { lab[3 * i], lab[3 * i + 1], lab[3 * i + 2] };
			double b[3] = { ref_lab[3 * i], ref_lab[3 * i + 1], ref_lab[3 * i + 2] };

			d[n] = colour_delta_e2000(a, b);
			sum += d[n++];
		}
	*mean = n ? sum / n : NAN;
	qsort(d, n, sizeof(double), bench_compare_double);
	*p95 = n ? d[(int)ceil(0.95 * n) - 1] : NAN;
	free(d);
}

struct config {
	const char *knob;
	char label[48];
	struct render_quality q;
};

static int add(struct config *c, int n, const char *knob, const struct render_quality *q,
	       const char *fmt, double v)
{
	c[n].knob = knob;
	c[n].q = *q;
	snprintf(c[n].label, sizeof(c[n].label), fmt, v);
	return n + 1;
}

static int render_chart(void)
{
	static struct config cf[64];
	static const double steps[] = { 2, 10, 20, 40 };
	static const int angles[] = { 11, 23, 91 }, periods[] = { 50, 100, 250, 500 };
	static const int samples[] = { 1, 4, 8, 128 }, layers[] = { 1, 2, 4, 12 };
	static const double mcs[] = { 1e3, 1e4, 1e5, 1e6 };
	struct render_quality d, q, ref_q;
	struct render_scene scene;
	struct resources res;
	float *ref_lab = malloc(sizeof(float) * 3 * SIZE * SIZE);
	float *ref_alpha = malloc(sizeof(float) * SIZE * SIZE);
	float *lab = malloc(sizeof(float) * 3 * SIZE * SIZE);
	float *alpha = malloc(sizeof(float) * SIZE * SIZE);
	struct point pts_mean[64], pts_p95[64], pts_build[64];
	double ref_ms;
	int n = 0;
	FILE *f;

	if (!ref_lab || !ref_alpha || !lab || !alpha)
		return -ENOMEM;
	quality_default(&d);
	quality_reference(&ref_q);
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
	n = add(cf, n, "texture", &q, "no texture", 0);
	q = d;
	q.coherent_tint = 0;
	n = add(cf, n, "tint", &q, "untinted", 0);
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

	if (setup_at(&ref_q, 2, &scene, &res) || render_at(&scene, &ref_ms, ref_lab, ref_alpha))
		return -1;
	printf("\nrender: akoya-rose, 4 lights, %d x %d, %d threads; reference 2 nm, 91 angles, "
	       "1000 periods, 128 disorder samples, MC blur 1e6 paths/row: %.1f ms/frame, tables "
	       "%.1f s + MC %.1f s\n", SIZE, SIZE, omp_get_max_threads(), ref_ms, res.tables_s,
	       res.mc_s);
	resources_free(&res);
	f = open_dat("render.dat", "knob label ms_per_frame mean_dE p95_dE tables_s mc_s");
	printf("  %-28s %10s %9s %9s %10s %8s\n", "configuration", "ms/frame", "mean dE",
	       "p95 dE", "tables s", "MC s");
	for (int i = 0; i < n; i++) {
		double ms, mean, p95;

		if (setup_at(&cf[i].q, 1, &scene, &res) || render_at(&scene, &ms, lab, alpha)) {
			fprintf(stderr, "chart: %s failed\n", cf[i].label);
			return -1;
		}
		delta_e(lab, alpha, ref_lab, ref_alpha, &mean, &p95);
		fprintf(f, "%s \"%s\" %.6g %.6g %.6g %.6g %.6g\n", cf[i].knob, cf[i].label, ms, mean,
			p95, res.tables_s, res.mc_s);
		printf("  %-28s %10.2f %9.3f %9.3f %10.2f %8.2f\n", cf[i].label, ms, mean, p95,
		       res.tables_s, res.mc_s);
		fflush(stdout);
		pts_mean[i].t = pts_p95[i].t = ms;
		pts_mean[i].err = mean;
		pts_p95[i].err = p95;
		snprintf(pts_mean[i].label, sizeof(pts_mean[i].label), "%s", cf[i].label);
		snprintf(pts_p95[i].label, sizeof(pts_p95[i].label), "%s", cf[i].label);
		pts_build[i] = pts_mean[i];
		pts_build[i].t = res.tables_s + res.mc_s;
		resources_free(&res);
	}
	fclose(f);
	printf("  Pareto front: %d points (mean, frame time), %d (p95, frame time), %d (mean, "
	       "table build time)\n", write_pareto(pts_mean, n, "render_pareto_mean.dat"),
	       write_pareto(pts_p95, n, "render_pareto_p95.dat"),
	       write_pareto(pts_build, n, "render_pareto_build.dat"));
	free(ref_lab);
	free(ref_alpha);
	free(lab);
	free(alpha);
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
