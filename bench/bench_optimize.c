/* The lighting optimiser (issue 7): plan evaluations per second for a 50-pearl population and
 * 16 candidate LEDs (the aim: >= 10,000 a second on both cores), on one core and on
 * both (OpenMP threads over the pearls), medians of REPEATS runs, next to the code path before
 * the speed-up of plan_fisher.c (kept below as the baseline, timed in the same run) — for
 * random sparse plans (four patterns of 1-4 LEDs), one a call and in batches of 64, for the
 * candidates of a local-search step (what plan_search scores: every move from a four-pattern
 * plan, one batch) and for dense plans (every LED on in every pattern); and the time of a whole
 * `pearlrig optimize` at its defaults on config/sim.ini (the aim: <= 60 s), cold (tables built
 * into a fresh cache) and warm. The basis is rendered at 1/4 resolution here: an evaluation's
 * cost does not depend on it. Per CPU-second figures count every thread's CPU time (OpenMP's
 * waiting threads included), so they are less sensitive to other load on the machine than the
 * per-second ones. */
#include <errno.h>
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "bench_util.h"
#include "cli.h"
#include "light_basis.h"
#include "plan_fisher.h"
#include "plan_search.h"
#include "rng.h"
#include "sensor_model.h"
#include "sim_world.h"

#define PEARLS 50
#define LEDS 16
#define PLANS 512
#define DENSE_PLANS 64
#define REPEATS 5
#define P PLAN_PARAM_COUNT

/* 16 LEDs 56.6 mm from the seat: the default rig's four at 45°, rings of six at 65° and 85° */
static void led_at(struct render_light *l, double el_deg, double az_deg)
{
	double e = el_deg * M_PI / 180, a = az_deg * M_PI / 180, d = 56.57;

	memset(l, 0, sizeof(*l));
	l->kind = RENDER_LIGHT_DISC;
	l->radius_mm = 2.5;
	l->power = 3200;
	illuminant_from_name(&l->spectrum, "D65");
	l->position_mm[0] = d * sin(e) * cos(a);
	l->position_mm[1] = d * sin(e) * sin(a);
	l->position_mm[2] = d * cos(e);
}

static int build(struct plan_pearl *pearls, struct plan_problem *pb, const char *cache_dir)
{
	struct sim_geometry g;
	struct sim_population pop;
	struct sim_world *w;
	char err[512];

	sim_geometry_default(&g);
	sim_population_default(&pop);
	if (sim_world_create(&w, &g, &pop, cache_dir))
		return -1;
	plan_problem_init(pb);
	pb->sensor.frame_per_radiance_us = SENSOR_E_PER_RADIANCE_US / 10000.0;
	pb->sensor.noise_gain = 1e-4;
	pb->sensor.read_var = 9e-8;
	for (int p = 0; p < PLAN_PARAM_COUNT; p++)
		pb->prior_sigma[p] = 0.1;
	for (int i = 0; i < PEARLS; i++) {
		struct sim_pearl_truth t;
		struct render_scene sc;
		struct light_basis_scene s;
		struct light_basis_options o;
		const struct nacre_tables *tb[3];

		sim_population_draw(&pop, 1, (uint64_t)i, &t);
		for (int k = 0; k < 3; k++) {
			struct nacre n = t.nacre;

			n.aragonite_nm += 5.0 * (k - 1);
			if (sim_world_tables(w, &n, &tb[k], err, sizeof(err))) {
				fprintf(stderr, "bench_optimize: %s\n", err);
				return -1;
			}
		}
		sim_pearl_scene(&t, &sc);
		memset(&s, 0, sizeof(s));
		s.pearl = sc.pearl;
		s.pearl.tables = tb[1];
		s.blur = sc.blur;
		s.tables_thin = tb[0];
		s.tables_thick = tb[2];
		s.aragonite_step_nm = 5;
		s.camera = sc.camera;
		s.camera.kind = RENDER_CAMERA_PINHOLE;
		s.camera.width = 640;
		s.camera.height = 480;
		s.camera.focal_length_mm = g.focal_length_mm;
		s.camera.sensor_width_mm = g.sensor_width_mm;
		memcpy(s.camera.position_mm, g.camera_position_mm, sizeof(s.camera.position_mm));
		memcpy(s.camera.target_mm, g.camera_target_mm, sizeof(s.camera.target_mm));
		memcpy(s.camera.up, g.camera_up, sizeof(s.camera.up));
		s.led_count = LEDS;
		for (int l = 0; l < LEDS; l++) {
			if (l < 4)
				led_at(&s.leds[l], 45, 90.0 * l);
			else if (l < 10)
				led_at(&s.leds[l], 65, 60.0 * (l - 4) + 30);
			else
				led_at(&s.leds[l], 85, 60.0 * (l - 10));
			for (int c = 0; c < 3; c++)
				s.enclosure_rgb[l][c] = 0.02 / LEDS;
		}
		light_basis_options_default(&o);
		o.downsample = 4;
		o.sensor = &pb->sensor;
		o.highlight_share = 0.02;
		if (light_basis_compute(&s, &o, &pearls[i]))
			return -1;
	}
	sim_world_destroy(w);
	pb->pearls = pearls;
	pb->pearl_count = PEARLS;
	pb->led_count = LEDS;
	plan_problem_pick_saturation_pearls(pb);
	return 0;
}

/* ---- the baseline: plan_fisher.c's evaluation before the speed-up (commit 953b48c) --------
 * Per plan and pearl (OpenMP over both), every pattern from the tables, entry by entry; the
 * bound by the general CRB. */

static void baseline_hv_position(double t, int *k, double *x)
{
	const double t1 = 1e-11; /* plan_hv_level(1) */
	double u;

	if (!(t > 0)) {
		*k = 0;
		*x = 0;
	} else if (t <= t1) {
		*k = 0;
		*x = t / t1;
	} else {
		/* log10 t = ln t / ln 10 (log is the cheaper call) */
		u = (log(t) * (1 / M_LN10) + 11.0) * ((PLAN_HV_COUNT - 2) / 11.0) + 1;
		if (u >= PLAN_HV_COUNT - 1) {
			*k = PLAN_HV_COUNT - 2;
			*x = 1;
		} else {
			*k = (int)u;
			*x = u - *k;
		}
	}
}

static void baseline_pattern(const struct plan_problem *pb, int pearl, const double *drive,
			     double exposure_us, double *F)
{
	const struct plan_pearl *pp = &pb->pearls[pearl];
	const struct plan_sensor *s = &pb->sensor;
	int L = pb->led_count, on[PLAN_MAX_LEDS], n = 0;
	double g = s->frame_per_radiance_us * exposure_us;
	double w[PLAN_MAX_LEDS][P];

	for (int l = 0; l < L; l++)
		if (drive[l] > 0)
			on[n++] = l;
	if (pp->hvar) { /* (the bench's pearls have their tables) */
		/* own: each LED with itself (upper triangle); cross: Σ_t w_t[p] v_t[p][q] with
		 * v_t = Σ_{u>t} G[t][u] ∘ w_u (the (u, t) blocks are its transpose) */
		double own[P * P] = { 0 }, cross[P * P] = { 0 };

		for (int t = 0; t < n; t++) {
			int l = on[t], kp[P];
			const double *bl = pp->beta + (size_t)l * L * P;
			const double *Gll = pp->gram + ((size_t)l * L + l) * P * P;
			const double *tab = pp->hvar + (size_t)l * PLAN_HV_COUNT * P * P;
			double xp[P], inv[P], gd2 = g * g * drive[l] * drive[l];

			/* per parameter: κ_lp = Σ_m d_m β[l][m][p] / β[l][l][p], t_lp = a g κ peak_l;
			 * with one LED on κ = d_l for every parameter */
			for (int p = 0; p < P; p++) {
				double tl;

				if (n == 1 && p > 0) {
					kp[p] = kp[0];
					xp[p] = xp[0];
					inv[p] = inv[0];
					continue;
				}
				if (n == 1) {
					tl = s->noise_gain * g * drive[l] * pp->peak[l];
				} else {
					double m = 0, own_b = bl[(size_t)l * P + p];

					for (int u = 0; u < n; u++)
						m += drive[on[u]] * bl[(size_t)on[u] * P + p];
					tl = s->noise_gain * g * (own_b > 0 ? m / own_b : drive[l]) *
					     pp->peak[l];
				}
				baseline_hv_position(tl, &kp[p], &xp[p]);
				inv[p] = 1.0 / (tl + pp->hv_b);
			}
			if (n == 1) {
				/* one LED: a single t, one interpolation per entry */
				const double *a0 = tab + (size_t)kp[0] * P * P, *a1 = a0 + P * P;
				double c = gd2 * inv[0], x = xp[0];

				for (int p = 0; p < P; p++)
					for (int q = p; q < P; q++) {
						int i = p * P + q;

						own[i] += c * (a0[i] + (a1[i] - a0[i]) * x);
					}
				continue;
			}
			/* from its table: h_pq at t_lp and t_lq, averaged */
			for (int p = 0; p < P; p++) {
				const double *a0 = tab + (size_t)kp[p] * P * P, *a1 = a0 + P * P;
				double h, G = Gll[p * P + p], half = 0.5 * gd2;

				for (int q = p; q < P; q++) {
					const double *b0 = tab + (size_t)kp[q] * P * P, *b1 = b0 + P * P;
					int i = p * P + q;
					double hp = inv[p] * (a0[i] + (a1[i] - a0[i]) * xp[p]);
					double hq = inv[q] * (b0[i] + (b1[i] - b0[i]) * xp[q]);

					own[i] += half * (hp + hq);
				}
				/* its weight in the pairs with other LEDs: g d_l √(h_pp / G_pp) */
				h = inv[p] * (a0[p * P + p] + (a1[p * P + p] - a0[p * P + p]) * xp[p]);
				w[t][p] = G > 0 && h > 0 ? g * drive[l] * sqrt(h / G) : 0;
			}
		}
		for (int t = 0; t + 1 < n; t++) {
			double v[P * P] = { 0 };

			for (int u = t + 1; u < n; u++) {
				const double *B = pp->gram + ((size_t)on[t] * L + on[u]) * P * P;
				const double *wu = w[u];

				for (int p = 0; p < P; p++)
					for (int q = 0; q < P; q++)
						v[p * P + q] += B[p * P + q] * wu[q];
			}
			for (int p = 0; p < P; p++)
				for (int q = 0; q < P; q++)
					cross[p * P + q] += w[t][p] * v[p * P + q];
		}
		for (int p = 0; p < P; p++)
			for (int q = p; q < P; q++) {
				double f = F[p * P + q] + own[p * P + q] + cross[p * P + q] +
					   cross[q * P + p];

				F[p * P + q] = F[q * P + p] = f;
			}
	}
}

static int baseline_evaluate(const struct plan_problem *pb, const struct plan *plans, int count,
			     struct plan_eval *out)
{
	size_t stride = (size_t)P * P, np = (size_t)pb->pearl_count;
	double *buf = calloc((size_t)count * np * stride, sizeof(double));

	if (!buf)
		return -ENOMEM;
#pragma omp parallel for collapse(2) schedule(dynamic, 4) \
	if ((long)count * pb->pearl_count >= 32)
	for (int c = 0; c < count; c++)
		for (int i = 0; i < pb->pearl_count; i++) {
			double *F = buf + ((size_t)c * np + (size_t)i) * stride;

			for (int k = 0; k < plans[c].pattern_count; k++)
				baseline_pattern(pb, i, plans[c].drive[k], plans[c].exposure_us[k], F);
		}
	for (int c = 0; c < count; c++) {
		struct plan_eval *e = &out[c];

		memset(e, 0, sizeof(*e));
		for (size_t i = 0; i < np; i++) {
			double A[P * P], cov[PLAN_GRADED * PLAN_GRADED];

			memcpy(A, buf + ((size_t)c * np + i) * stride, sizeof(A));
			for (int p = 0; p < P; p++)
				if (pb->prior_sigma[p] > 0)
					A[p * P + p] += 1.0 / (pb->prior_sigma[p] * pb->prior_sigma[p]);
			bool ok = !plan_crb_general(A, P, PLAN_GRADED, cov);

			for (int g = 0; g < PLAN_GRADED; g++) {
				double s = ok ? sqrt(cov[g * PLAN_GRADED + g]) : INFINITY;

				e->objective += s / pb->graded_scale[g];
				e->sigma_mean[g] += s;
			}
		}
		e->objective /= (double)np;
	}
	free(buf);
	return 0;
}

/* The baseline's pearls: the same blocks, the variance tables in the layout the old code read,
 * [L][PLAN_HV_COUNT][P][P] (now [L][P][PLAN_HV_COUNT][PLAN_HV_ROW]). */
static struct plan_pearl baseline_pearls[PEARLS];
static struct plan_problem baseline_pb;

static int baseline_setup(const struct plan_problem *pb)
{
	int L = pb->led_count;

	baseline_pb = *pb;
	baseline_pb.pearls = baseline_pearls;
	for (int i = 0; i < pb->pearl_count; i++) {
		const double *t = pb->pearls[i].hvar;
		double *o = malloc((size_t)L * PLAN_HV_COUNT * P * P * sizeof(double));

		if (!o || !t) {
			free(o);
			return -1;
		}
		for (int l = 0; l < L; l++)
			for (int k = 0; k < PLAN_HV_COUNT; k++)
				for (int p = 0; p < P; p++)
					for (int q = 0; q < P; q++)
						o[(((size_t)l * PLAN_HV_COUNT + k) * P + p) * P + q] =
							t[(((size_t)l * P + p) * PLAN_HV_COUNT + k) *
								  PLAN_HV_ROW + q];
		baseline_pearls[i] = pb->pearls[i];
		baseline_pearls[i].hvar = o;
	}
	return 0;
}

/* ---- plans ------------------------------------------------------------------------------- */

static void random_plans(struct plan *plans, int n, bool dense, uint64_t seed)
{
	struct rng r;

	rng_stream(&r, seed, 0);
	memset(plans, 0, (size_t)n * sizeof(*plans));
	for (int c = 0; c < n; c++) {
		plans[c].pattern_count = 4;
		for (int k = 0; k < 4; k++) {
			int on = 1 + (int)(rng_uniform(&r) * 4);

			for (int i = 0; i < (dense ? LEDS : on); i++) {
				int l = dense ? i : (int)(rng_uniform(&r) * LEDS);

				plans[c].drive[k][l] = 0.2 + 0.8 * rng_uniform(&r);
			}
			plans[c].exposure_us[k] = 200 + 2000 * rng_uniform(&r);
		}
	}
}

/* The candidates of one local-search step as plan_search scores them: every move (add or remove
 * an LED, swap one for one that is off, drop a pattern) from a four-pattern plan of three or four
 * LEDs each, every drive 1, exposures by the search's rule. Returns the count. */
static int search_step(const struct plan_problem *pb, struct plan *plans, int cap)
{
	static const uint64_t from[4] = { 0x1005, 0x1005 | 0x2, 0x4a40, 0x1009 };
	struct plan_search_options o;
	int n = 0;

	plan_search_options_default(&o);
	for (int k = 0; k < 4; k++) {
		uint64_t m = from[k];

		for (int l = 0; l < LEDS; l++)
			for (int l2 = -1; l2 < LEDS; l2++) {
				uint64_t mm[4];

				memcpy(mm, from, sizeof(mm));
				if (l2 < 0) /* LED l on or off */
					mm[k] = m ^ (1ull << l);
				else if (((m >> l) & 1) && !((m >> l2) & 1)) /* swap l for l2 */
					mm[k] = (m & ~(1ull << l)) | (1ull << l2);
				else
					continue;
				if (!mm[k] || n >= cap)
					continue;
				memset(&plans[n], 0, sizeof(plans[n]));
				plans[n].pattern_count = 4;
				for (int j = 0; j < 4; j++)
					for (int i = 0; i < LEDS; i++)
						if ((mm[j] >> i) & 1)
							plans[n].drive[j][i] = 1;
				if (!plan_allocate_exposures(pb, &o, &plans[n], NULL))
					n++;
			}
		if (n < cap) { /* drop pattern k */
			memset(&plans[n], 0, sizeof(plans[n]));
			for (int j = 0; j < 4; j++)
				if (j != k)
					for (int i = 0; i < LEDS; i++)
						plans[n].drive[plans[n].pattern_count][i] =
							(from[j] >> i) & 1 ? 1 : 0;
			for (int j = 0; j < 4; j++)
				if (j != k)
					plans[n].pattern_count++;
			if (!plan_allocate_exposures(pb, &o, &plans[n], NULL))
				n++;
		}
	}
	return n;
}

static double cpu_now_s(void)
{
	struct timespec t;

	clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
	return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

struct rates {
	double per_s, per_cpu_s; /* medians of REPEATS */
};

/* n plans evaluated `batch` a call on `threads` threads, by the current code or the baseline */
static struct rates rate(const struct plan_problem *pb, const struct plan *plans, int n,
			 int batch, int threads, bool baseline, struct plan_eval *e)
{
	double s[REPEATS], c[REPEATS];
	struct rates r;

	omp_set_num_threads(threads);
	for (int rep = 0; rep < REPEATS; rep++) {
		double t0 = bench_now_s(), c0 = cpu_now_s();

		for (int k = 0; k < n; k += batch) {
			int m = n - k < batch ? n - k : batch;

			if (baseline)
				baseline_evaluate(pb, plans + k, m, e + k);
			else
				plan_evaluate(pb, plans + k, m, e + k, NULL);
		}
		s[rep] = n / (bench_now_s() - t0);
		c[rep] = n / (cpu_now_s() - c0);
	}
	r.per_s = bench_median(s, REPEATS);
	r.per_cpu_s = bench_median(c, REPEATS);
	return r;
}

/* One line: the current code on one core and on both, the baseline the same, and how far the
 * two paths' objectives differ (they compute the same sums in another order). */
static void report(const struct plan_problem *pb, const char *what, const char *note,
		   const struct plan *plans, int n, int batch)
{
	struct plan_eval *e = malloc((size_t)n * sizeof(*e)), *eb = malloc((size_t)n * sizeof(*eb));
	struct rates r1, r2, b1, b2;
	double diff = 0;

	if (!e || !eb) {
		free(e);
		free(eb);
		return;
	}
	r1 = rate(pb, plans, n, batch, 1, false, e);
	b1 = rate(&baseline_pb, plans, n, batch, 1, true, eb);
	r2 = rate(pb, plans, n, batch, 2, false, e);
	b2 = rate(&baseline_pb, plans, n, batch, 2, true, eb);
	for (int c = 0; c < n; c++)
		if (isfinite(e[c].objective))
			diff = fmax(diff, fabs(e[c].objective - eb[c].objective) / e[c].objective);
	printf("  %s, %d a call%s: one core %.0f evaluations/s (%.0f per CPU-s), both cores %.0f/s "
	       "(%.0f per CPU-s); before: %.0f/s (%.0f), %.0f/s (%.0f); x%.2f per CPU-s, x%.2f on "
	       "both cores; objectives within %.1e\n",
	       what, batch, note, r1.per_s, r1.per_cpu_s, r2.per_s, r2.per_cpu_s, b1.per_s, b1.per_cpu_s,
	       b2.per_s, b2.per_cpu_s, r1.per_cpu_s / b1.per_cpu_s, r2.per_s / b2.per_s, diff);
	fflush(stdout);
	free(e);
	free(eb);
}

static double run_optimize(const char *pearlrig, const char *cache_dir, const char *out,
			   const char *options)
{
	char cmd[8192];
	double t0;

	snprintf(cmd, sizeof(cmd), "PEARLRIG_CACHE_DIR='%s' '%s' optimize --rig config/sim.ini "
		 "--out '%s' %s > /dev/null 2>&1", cache_dir, pearlrig, out, options);
	t0 = bench_now_s();
	if (system(cmd))
		return NAN;
	return bench_now_s() - t0;
}

int main(int argc, char **argv)
{
	static struct plan_pearl pearls[PEARLS];
	static struct plan plans[PLANS];
	struct plan_problem pb;
	char cache_buf[4096], pearlrig[4096], cold[] = "/tmp/pearlrig-bench-optimize-XXXXXX";
	const char *cache_dir = cli_cache_dir(cache_buf, sizeof(cache_buf));
	double t0 = bench_now_s(), cold_s, warm_s, search_s;
	char *slash;
	int n;
	double load[3];

	if (build(pearls, &pb, cache_dir)) {
		fprintf(stderr, "bench_optimize: cannot build the basis\n");
		return 1;
	}
	printf("bench_optimize: basis of %d pearls x %d LEDs at 1/4 resolution: %.1f s\n",
	       PEARLS, LEDS, bench_now_s() - t0);
	if (getloadavg(load, 3) == 3)
		printf("  load average %.2f %.2f %.2f on %d processors (other work shares the cores: "
		       "per CPU-second figures are the steadier)\n", load[0], load[1], load[2],
		       omp_get_num_procs());
	if (baseline_setup(&pb)) {
		fprintf(stderr, "bench_optimize: no variance tables for the baseline\n");
		return 1;
	}
	random_plans(plans, PLANS, false, 7);
	report(&pb, "sparse plans (4 patterns of 1-4 LEDs)", "", plans, PLANS, 1);
	report(&pb, "sparse plans (4 patterns of 1-4 LEDs)", "", plans, PLANS, 64);
	n = search_step(&pb, plans, PLANS);
	report(&pb, "a search step's candidates (every move from a 4-pattern plan)", "", plans, n, n);
	random_plans(plans, DENSE_PLANS, true, 7);
	report(&pb, "dense plans (16 LEDs in each of 4 patterns)", "", plans, DENSE_PLANS, 1);
	omp_set_num_threads(omp_get_num_procs());
	for (int i = 0; i < PEARLS; i++) {
		plan_pearl_free(&pearls[i]);
		free(baseline_pearls[i].hvar);
	}
	if (argc > 1 && !strcmp(argv[1], "--evaluations-only"))
		return 0;

	/* the whole command at its defaults, next to this binary's build directory */
	snprintf(pearlrig, sizeof(pearlrig), "%s", argv[0]);
	slash = strrchr(pearlrig, '/');
	if (slash)
		*slash = '\0';
	slash = strrchr(pearlrig, '/');
	if (slash)
		strcpy(slash, "/pearlrig");
	if (!mkdtemp(cold))
		return 1;
	cold_s = run_optimize(pearlrig, cold, "/tmp/pearlrig-bench-optimize.ini", "");
	warm_s = run_optimize(pearlrig, cold, "/tmp/pearlrig-bench-optimize.ini", "");
	search_s = run_optimize(pearlrig, cold, "/tmp/pearlrig-bench-optimize.ini",
				"--calibrate 0");
	printf("  pearlrig optimize --rig config/sim.ini (defaults: 50 pearls, 4 LEDs, 4 patterns, "
	       "kappa from 32 graded pearls): %.1f s with a cold table cache, %.1f s warm; "
	       "%.1f s warm without the kappa (--calibrate 0)\n", cold_s, warm_s, search_s);
	snprintf(cache_buf, sizeof(cache_buf), "rm -rf '%s' /tmp/pearlrig-bench-optimize.ini*",
		 cold);
	if (system(cache_buf))
		return 1;
	return 0;
}
