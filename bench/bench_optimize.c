/* The lighting optimiser (issue 7): plan evaluations per second for a 50-pearl population and
 * 16 candidate LEDs on both cores (the aim: >= 10,000), one plan a call and 64 a call,
 * sparse plans (four patterns of 1-4 LEDs: what the search scores) and dense ones (every LED
 * on in every pattern); and the time of a whole `pearlrig optimize` at its defaults on
 * config/sim.ini (the aim: <= 60 s), cold (tables built into a fresh cache) and warm. The
 * basis is rendered at 1/4 resolution here: an evaluation's cost does not depend on it. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "bench_util.h"
#include "cli.h"
#include "light_basis.h"
#include "plan_fisher.h"
#include "rng.h"
#include "sensor_model.h"
#include "sim_world.h"

#define PEARLS 50
#define LEDS 16
#define PLANS 512
#define REPEATS 5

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

static double cpu_now_s(void)
{
	struct timespec t;

	clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
	return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* evaluations per second of wall time (median of REPEATS); *per_cpu_s gets them per second of
 * CPU time, summed over the threads (less sensitive to other load on the machine) */
static double rate(const struct plan_problem *pb, const struct plan *plans, int batch,
		   double *per_cpu_s)
{
	struct plan_eval *e = malloc(PLANS * sizeof(*e));
	double s[REPEATS], c[REPEATS];

	for (int rep = 0; rep < REPEATS; rep++) {
		double t0 = bench_now_s(), c0 = cpu_now_s();

		for (int k = 0; k < PLANS; k += batch)
			plan_evaluate(pb, plans + k, batch, e + k, NULL);
		s[rep] = PLANS / (bench_now_s() - t0);
		c[rep] = PLANS / (cpu_now_s() - c0);
	}
	free(e);
	*per_cpu_s = bench_median(c, REPEATS);
	return bench_median(s, REPEATS);
}

static double run_optimize(const char *pearlrig, const char *cache_dir, const char *out)
{
	char cmd[8192];
	double t0;

	snprintf(cmd, sizeof(cmd), "PEARLRIG_CACHE_DIR='%s' '%s' optimize --rig config/sim.ini "
		 "--out '%s' > /dev/null 2>&1", cache_dir, pearlrig, out);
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
	double t0 = bench_now_s(), cold_s, warm_s;
	char *slash;

	if (build(pearls, &pb, cache_dir)) {
		fprintf(stderr, "bench_optimize: cannot build the basis\n");
		return 1;
	}
	printf("bench_optimize: basis of %d pearls x %d LEDs at 1/4 resolution: %.1f s\n",
	       PEARLS, LEDS, bench_now_s() - t0);
	for (int dense = 0; dense < 2; dense++) {
		double c1, c64, r1, r64;

		random_plans(plans, PLANS, dense, 7);
		r1 = rate(&pb, plans, 1, &c1);
		r64 = rate(&pb, plans, 64, &c64);
		printf("  %s plans (4 patterns): %.0f evaluations/s one a call, %.0f in batches of "
		       "64 (per CPU-second: %.0f, %.0f)\n",
		       dense ? "dense (16 LEDs each)" : "sparse (1-4 LEDs each)", r1, r64, c1, c64);
	}
	for (int i = 0; i < PEARLS; i++)
		plan_pearl_free(&pearls[i]);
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
	cold_s = run_optimize(pearlrig, cold, "/tmp/pearlrig-bench-optimize.ini");
	warm_s = run_optimize(pearlrig, cold, "/tmp/pearlrig-bench-optimize.ini");
	printf("  pearlrig optimize --rig config/sim.ini (defaults: 50 pearls, 4 LEDs, 4 patterns): "
	       "%.1f s with a cold table cache, %.1f s warm\n", cold_s, warm_s);
	snprintf(cache_buf, sizeof(cache_buf), "rm -rf '%s' /tmp/pearlrig-bench-optimize.ini*",
		 cold);
	if (system(cache_buf))
		return 1;
	return 0;
}
