/* The fitter's speed (issue 6): time to fit one pearl from four 640 × 480 frames on one core,
 * median over the pearls, and pearls per second with both cores fitting pearls side by side;
 * with the accuracy it reached on those pearls against the sim's truth.
 *
 * Frames are made as the sim camera makes them (sim/camera_sim.c's pinhole at the rig
 * geometry, disc LEDs, the enclosure behind the pearl and in its mirror; sim/sensor_model.c
 * with config/sim.ini's sensor, vignetting divided out as by a flat field), the plan and
 * population of config/sim.ini (aragonite 300–420 nm in 20 nm steps: the fitter's bank is
 * the same grid), the station's measurement (core/vision). Frames are rendered with every
 * core; only the fit is timed.
 *
 *   bench_grade [COUNT [PERTURBATION [SEED [FIRST]]]]   (pearls FIRST .. FIRST + COUNT − 1)
 *
 * PERTURBATION: none (default), jpeg (8-bit JPEG, quality 95, through OpenCV), blur (a
 * 1.5 px Gaussian defocus), noise2 (twice the sensor's noise), cast (red × 1.06, blue
 * × 0.94), offcentre (the pearl 5 mm off the axis); smooth (no perturbation, but every
 * pearl a sphere without grain: the model's own family). Prints; never fails on time.
 * BENCH_GRADE_VERBOSE set: a line per pearl; BENCH_GRADE_NO_BATCH set: no two-core batch. */
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "bench_util.h"
#include "cli.h"
#include "pearl_fit.h"
#include "render.h"
#include "rng.h"
#include "sensor_model.h"
#include "sim_world.h"
#include "vision.h"

#define W 640
#define H 480
#define NPAT 4
#define MAXN 400
#define BATCH 10  /* pearls kept for the two-core batch */

static const char *const pat_name[NPAT] = { "ring", "right", "top", "left-bottom" };
static const double pat_drive[NPAT][4] = { { 1, 1, 1, 1 }, { 1, 0, 0, 0 }, { 0, 1, 0, 0 },
					   { 0, 0, 1, 1 } };
static const double pat_exposure_us[NPAT] = { 3000, 10000, 10000, 6000 };

static struct sim_geometry geom;
static struct sensor_model sensor;
static struct pearl_fit_rig rig;

static double thread_cpu_s(void)
{
	struct timespec t;

	clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
	return t.tv_sec + 1e-9 * t.tv_nsec;
}

static void setup_rig(void)
{
	double max_dn = sensor_model_max_dn(&sensor) - sensor.black_level_dn;

	memset(&rig, 0, sizeof(rig));
	rig.camera.width = W;
	rig.camera.height = H;
	rig.camera.fill = 0.8;
	rig.camera.kind = RENDER_CAMERA_PINHOLE;
	rig.camera.focal_length_mm = geom.focal_length_mm;
	rig.camera.sensor_width_mm = geom.sensor_width_mm;
	memcpy(rig.camera.position_mm, geom.camera_position_mm, sizeof(double) * 3);
	memcpy(rig.camera.target_mm, geom.camera_target_mm, sizeof(double) * 3);
	memcpy(rig.camera.up, geom.camera_up, sizeof(double) * 3);
	rig.led_count = geom.led_count;
	for (int k = 0; k < geom.led_count; k++) {
		struct render_light *l = &rig.leds[k];

		l->kind = RENDER_LIGHT_DISC;
		memcpy(l->position_mm, geom.leds[k].position_mm, sizeof(double) * 3);
		l->radius_mm = geom.leds[k].radius_mm;
		l->power = geom.leds[k].power;
		l->spectrum = geom.leds[k].spectrum;
	}
	rig.pattern_count = NPAT;
	for (int p = 0; p < NPAT; p++) {
		snprintf(rig.pattern_name[p], sizeof(rig.pattern_name[p]), "%s", pat_name[p]);
		memcpy(rig.drive[p], pat_drive[p], sizeof(pat_drive[p]));
		rig.frame_per_radiance[p] =
			pat_exposure_us[p] * sensor.e_per_radiance_us / sensor.full_well_e;
	}
	rig.noise_gain = 1.0 / sensor.full_well_e;
	rig.noise_floor = pow(sensor.read_noise_e / sensor.full_well_e, 2) +
			  1.0 / 12 / (max_dn * max_dn);
	rig.saturation_level = 0.999;
}

static double lit_share(const double *drive)
{
	double on = 0, all = 0;

	for (int c = 0; c < geom.led_count; c++) {
		const double *p = geom.leds[c].position_mm;
		double d2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
		double e = geom.leds[c].power / (d2 > 1 ? d2 : 1);

		all += e;
		on += e * drive[c];
	}
	return all > 0 ? on / all : 0;
}

/* The sim camera's radiance of the seated pearl under pattern p (camera_sim.c). */
static int radiance(const struct sim_pearl_truth *t, const struct nacre_tables *tab, int p,
		    struct image *rad)
{
	double share = lit_share(pat_drive[p]), bg[3];
	struct render_scene s;
	struct render_context *ctx;
	struct render_output out;
	int err;

	for (int c = 0; c < 3; c++)
		bg[c] = geom.enclosure_rgb[c] * share;
	sim_pearl_scene(t, &s);
	s.pearl.tables = tab;
	s.camera = rig.camera;
	s.light_count = 0;
	for (int c = 0; c < geom.led_count; c++)
		if (pat_drive[p][c] > 0) {
			s.lights[s.light_count] = rig.leds[c];
			s.lights[s.light_count].power *= pat_drive[p][c];
			s.light_count++;
		}
	s.surroundings.kind = RENDER_SURROUNDINGS_UNIFORM;
	memcpy(s.surroundings.top_rgb, bg, sizeof(bg));
	memcpy(s.surroundings.bottom_rgb, bg, sizeof(bg));
	s.mask = RENDER_MASK_ALL;
	err = render_prepare(&s, &ctx);
	if (err)
		return err;
	err = render_output_init_composite(&out, &s);
	if (!err)
		err = render_components(ctx, &out);
	if (!err)
		err = image_init(rad, W, H, 3);
	if (!err)
		for (size_t i = 0; i < (size_t)W * H; i++) {
			const float *in = out.composite.pixels + 4 * i;

			for (int c = 0; c < 3; c++)
				rad->pixels[3 * i + c] = (float)(in[c] * in[3] + bg[c] * (1 - in[3]));
		}
	render_output_free(&out);
	render_context_free(ctx);
	return err;
}

static void blur_image(struct image *img, double sigma)
{
	int r = (int)ceil(3 * sigma), n = 2 * r + 1;
	double k[64], ks = 0;
	struct image tmp;

	for (int i = 0; i < n; i++)
		ks += k[i] = exp(-0.5 * (i - r) * (i - r) / (sigma * sigma));
	if (image_init(&tmp, img->width, img->height, 3))
		return;
	for (int pass = 0; pass < 2; pass++) {
		const struct image *src = pass ? &tmp : img;
		struct image *dst = pass ? img : &tmp;

#pragma omp parallel for schedule(static)
		for (int y = 0; y < img->height; y++)
			for (int x = 0; x < img->width; x++)
				for (int c = 0; c < 3; c++) {
					double s = 0;

					for (int i = 0; i < n; i++) {
						int xx = pass ? x : x + i - r, yy = pass ? y + i - r : y;

						xx = xx < 0 ? 0 : xx >= img->width ? img->width - 1 : xx;
						yy = yy < 0 ? 0 : yy >= img->height ? img->height - 1 : yy;
						s += k[i] * image_at(src, xx, yy)[c];
					}
					image_at(dst, x, y)[c] = (float)(s / ks);
				}
	}
	image_free(&tmp);
}

/* The frames of one pearl, perturbed; 0 or an error. */
static int make_frames(const struct sim_pearl_truth *t, const struct nacre_tables *tab,
		       const char *perturb, uint64_t seq, struct image *frames)
{
	for (int p = 0; p < NPAT; p++) {
		struct image rad = { 0 }, raw = { 0 };
		int err = radiance(t, tab, p, &rad);

		if (err)
			return err;
		if (!strcmp(perturb, "blur"))
			blur_image(&rad, 1.5);
		memset(&frames[p], 0, sizeof(frames[p]));
		err = sensor_model_apply(&sensor, &rad,
					 rig.frame_per_radiance[p] * sensor.full_well_e /
						 sensor.e_per_radiance_us,
					 1, 7, seq * NPAT + p, &frames[p], &raw);
		image_free(&rad);
		image_free(&raw);
		if (err)
			return err;
		for (int y = 0; y < H; y++)
			for (int x = 0; x < W; x++) {
				double v = sensor_model_vignette(&sensor, W, H, x + 0.5, y + 0.5);
				float *px = image_at(&frames[p], x, y);

				for (int c = 0; c < 3; c++)
					if (px[c] < 1)
						px[c] = (float)fmin(px[c] / v, 1);
			}
		if (!strcmp(perturb, "noise2")) {
			/* another 3 × the model's variance: twice the noise's standard deviation */
			struct rng r;

			rng_stream(&r, 99, seq * NPAT + p);
			for (size_t i = 0; i < (size_t)W * H * 3; i++) {
				float *v = &frames[p].pixels[i];
				double var = rig.noise_gain * (*v > 0 ? *v : 0) + rig.noise_floor;

				if (*v < 0.999f)
					*v = (float)fmin(1, fmax(0, *v + sqrt(3 * var) * rng_gaussian(&r)));
			}
		}
		if (!strcmp(perturb, "cast"))
			for (size_t i = 0; i < (size_t)W * H; i++) {
				frames[p].pixels[3 * i] = fminf(1, frames[p].pixels[3 * i] * 1.06f);
				frames[p].pixels[3 * i + 2] *= 0.94f;
			}
		if (!strcmp(perturb, "jpeg")) {
			char path[64], e[256];
			struct image back = { 0 };

			snprintf(path, sizeof(path), "/tmp/bench-grade-%d-%d.jpg", (int)getpid(), p);
			err = image_write_8bit(&frames[p], path, e, sizeof(e));
			if (!err)
				err = image_read_8bit(&back, path, e, sizeof(e));
			unlink(path);
			if (err)
				return err;
			image_free(&frames[p]);
			frames[p] = back;
		}
	}
	return 0;
}

struct outcome {
	int index, status, evaluations;
	double wall_s, cpu_s, l_true, l_err, l_sd, d_err, t_err;
	int shape, family;
};

static int luster_class(double l)
{
	int k = (int)floor(l / 0.25);

	return k < 0 ? 0 : k > 3 ? 3 : k;
}

int main(int argc, char **argv)
{
	int count = argc > 1 ? atoi(argv[1]) : 10;
	const char *perturb = argc > 2 ? argv[2] : "none";
	uint64_t seed = argc > 3 ? strtoull(argv[3], NULL, 10) : 2027;
	uint64_t first = argc > 4 ? strtoull(argv[4], NULL, 10) : 0;
	struct sim_population pop;
	struct nacre_table_spec spec;
	struct nacre_bank bank = { 0 };
	static struct nacre_tables bank_tables[PEARL_FIT_MAX_BANK];
	static struct outcome out[MAXN];
	static struct image frames[BATCH + 1][NPAT];
	static struct sim_pearl_truth truth[MAXN];
	static struct pearl_fit_input input[BATCH + 1];
	char cache_buf[4096];
	const char *cache = cli_cache_dir(cache_buf, sizeof(cache_buf));
	double wall[MAXN], cpu[MAXN], t0, batch_s;
	int n_ok = 0, class_right = 0, ns = 0, nacre_count, nbatch;

	if (count < 1 || count > MAXN) {
		fprintf(stderr, "bench_grade: COUNT must be 1..%d\n", MAXN);
		return 1;
	}
	sim_geometry_default(&geom);
	sensor_model_default(&sensor);
	sensor.vignetting = 0.1;
	setup_rig();
	sim_population_default(&pop);
	pop.aragonite_nm_step = 20; /* config/sim.ini */
	sim_table_spec(&spec);
	nacre_count = (int)lround((pop.aragonite_nm_max - pop.aragonite_nm_min) /
				  pop.aragonite_nm_step) + 1;
	for (int e = 0; e < nacre_count; e++) {
		struct nacre nc;
		enum nacre_tables_source src;
		int se;

		nacre_default(&nc);
		nc.periods = pop.nacre_periods;
		nc.aragonite_nm = pop.aragonite_nm_min + e * pop.aragonite_nm_step;
		if (nacre_tables_get(&nc, &spec, cache, &bank_tables[e], &src, &se)) {
			fprintf(stderr, "bench_grade: cannot build the nacre tables\n");
			return 1;
		}
		bank.aragonite_nm[e] = nc.aragonite_nm;
		bank.tables[e] = &bank_tables[e];
		bank.count++;
	}
	/* per pearl: the frames and the station's measurement with every core, then the fit
	 * on one core (timed); the first BATCH pearls' frames are kept for the batch */
	for (int i = 0; i < count; i++) {
		struct vision_params vp;
		struct pearl_fit_input *in = &input[i < BATCH ? i : BATCH];
		struct pearl_fit_result r;
		struct outcome *o = &out[i];
		struct image *fr = frames[i < BATCH ? i : BATCH];
		double c0, w0;
		int e;

		omp_set_num_threads(2);
		sim_population_draw(&pop, seed, first + (uint64_t)i, &truth[i]);
		if (!strcmp(perturb, "offcentre")) {
			truth[i].pearl.position_mm[0] = 4;
			truth[i].pearl.position_mm[1] = 3;
		}
		if (!strcmp(perturb, "smooth")) {
			/* the model's own family: a sphere, no grain */
			truth[i].pearl.shape = RENDER_SHAPE_SPHERE;
			truth[i].pearl.axis_ratio = 1;
			truth[i].pearl.taper = 0;
			truth[i].pearl.relief_amplitude = 0;
			truth[i].grain = 0;
			truth[i].pearl.grain_strength = 0;
			truth[i].pearl.grain_sheen = 0;
		}
		e = (int)lround((truth[i].nacre.aragonite_nm - pop.aragonite_nm_min) /
				pop.aragonite_nm_step);
		if (make_frames(&truth[i], bank.tables[e], perturb, (uint64_t)i, fr)) {
			fprintf(stderr, "bench_grade: cannot make the frames\n");
			return 1;
		}
		memset(in, 0, sizeof(*in));
		in->frame_count = NPAT;
		for (int p = 0; p < NPAT; p++)
			in->frames[p] = &fr[p];
		vision_params_default(&vp);
		vp.mm_per_px = geom.sensor_width_mm / W * geom.camera_position_mm[2] /
			       geom.focal_length_mm;
		vision_measure(&fr[0], &vp, &in->measurement);

		omp_set_num_threads(1);
		c0 = thread_cpu_s();
		w0 = bench_now_s();
		if (pearl_fit(&rig, &bank, in, NULL, &r)) {
			fprintf(stderr, "bench_grade: pearl %d: the fit failed\n", i);
			return 1;
		}
		o->wall_s = bench_now_s() - w0;
		o->cpu_s = thread_cpu_s() - c0;
		o->index = i;
		o->status = r.status;
		o->evaluations = r.evaluations;
		o->shape = truth[i].pearl.shape;
		o->family = truth[i].family;
		o->l_true = truth[i].luster;
		o->l_err = log(r.param[FIT_ROUGHNESS_M].value / 0.35) / log(1.0 / 7) - truth[i].luster;
		o->l_sd = r.ln_roughness_stderr / log(7.0);
		o->d_err = r.param[FIT_DIAMETER_MM].value - truth[i].pearl.diameter_mm;
		o->t_err = r.param[FIT_ARAGONITE_NM].value - truth[i].nacre.aragonite_nm;
		wall[i] = o->wall_s;
		cpu[i] = o->cpu_s;
		if (r.status == FIT_OK) {
			n_ok++;
			class_right += luster_class(o->l_true + o->l_err) == luster_class(o->l_true);
		}
		if (getenv("BENCH_GRADE_VERBOSE"))
			printf("  pearl %3d %-7s %-6s g %.2f %-16s l %.3f %+.3f ±%.3f  D %+.3f  t %+.1f  chi2 %.2f (%.2f)  %3d evals %5.0f ms (%5.0f CPU)  %s\n",
			       (int)(first + i), sim_body_family_name(truth[i].family),
			       truth[i].pearl.shape == RENDER_SHAPE_SPHERE ? "sphere" : "other",
			       truth[i].grain, pearl_fit_status_name(r.status), o->l_true, o->l_err, o->l_sd, o->d_err,
			       o->t_err, r.reduced_chi2, r.reduced_chi2_texture, r.evaluations,
			       1e3 * o->wall_s, 1e3 * o->cpu_s, r.reason);
		if (i >= BATCH)
			for (int p = 0; p < NPAT; p++)
				image_free(&fr[p]);
	}
	/* both cores: pearls side by side, one thread each */
	omp_set_num_threads(2);
	nbatch = count < BATCH ? count : BATCH;
	if (getenv("BENCH_GRADE_NO_BATCH"))
		nbatch = 0;
	t0 = bench_now_s();
#pragma omp parallel for schedule(dynamic, 1) num_threads(2)
	for (int i = 0; i < nbatch; i++) {
		struct pearl_fit_result r;

		pearl_fit(&rig, &bank, &input[i], NULL, &r);
	}
	batch_s = bench_now_s() - t0;

	printf("grade fit: %d simulated pearls (config/sim.ini plan, 640 x 480, downsample 2), "
	       "perturbation %s\n", count, perturb);
	printf("  one core, per pearl              median %8.1f ms wall, %8.1f ms CPU (aim <= 150 ms)\n",
	       1e3 * bench_median(wall, count), 1e3 * bench_median(cpu, count));
	{
		double ev[MAXN];

		for (int i = 0; i < count; i++)
			ev[i] = out[i].evaluations;
		printf("  model evaluations per pearl      median %5.0f\n", bench_median(ev, count));
	}
	if (nbatch)
		printf("  both cores, batch of %2d         %8.2f pearls/s\n", nbatch,
		       nbatch / batch_s);
	printf("  gradable (status ok)             %d of %d\n", n_ok, count);
	if (n_ok) {
		double al[MAXN], ad[MAXN], at[MAXN];

		for (int i = 0; i < count; i++)
			if (out[i].status == FIT_OK) {
				al[ns] = fabs(out[i].l_err);
				ad[ns] = fabs(out[i].d_err);
				at[ns] = fabs(out[i].t_err);
				ns++;
			}
		double ml = bench_median(al, ns), md = bench_median(ad, ns), mt = bench_median(at, ns);

		/* bench_median sorted them: the last is the largest */
		printf("  of those: luster class right     %d of %d (classes every 0.25 in l)\n",
		       class_right, n_ok);
		printf("            median |l error|       %.4f (largest %.4f)\n", ml, al[ns - 1]);
		printf("            median |diameter err|  %.4f mm (largest %.4f)\n", md, ad[ns - 1]);
		printf("            median |aragonite err| %.2f nm (largest %.2f)\n", mt, at[ns - 1]);
	}
	for (int i = 0; i < (count < BATCH ? count : BATCH); i++)
		for (int p = 0; p < NPAT; p++)
			image_free(&frames[i][p]);
	for (int e = 0; e < bank.count; e++)
		nacre_tables_free(&bank_tables[e]);
	return 0;
}
