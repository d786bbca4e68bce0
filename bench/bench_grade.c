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
 * PERTURBATION: none (default), jpeg (8-bit JPEG, quality 95, through OpenCV), jpeg85
 * (quality 85 as `evaluate --perturb jpeg:85`: the fit's noise with an 8-bit source's, and each
 * frame's compression error, core/jpeg_error.h, in its weights), blur (a
 * 1.5 px Gaussian defocus), noise2 (twice the sensor's noise), cast (red × 1.06, blue
 * × 0.94), offcentre (the pearl 5 mm off the axis); smooth (no perturbation, but every
 * pearl a sphere without grain: the model's own family). Prints; never fails on time.
 *
 * Blemishes: per gradable pearl the estimated density (spots found / usable zone) against the
 * truth pearl_fit_visible_blemish_density (the renderer's spots with centres in the zone):
 * error mean, 95th percentile of |error|, bias, the surface class (config/grades.ini, or
 * BENCH_GRADE_TABLE) right, and spots found on pearls with no true spot in the zone.
 * BENCH_GRADE_VERBOSE=1 adds a line per pearl (true visible density and spots, found spots
 * and zone); BENCH_GRADE_SPOTS=1 also a line per true spot near the zone ("truthspot PEARL
 * X Y COS": full-frame pixel of its centre, cosine of its normal to the camera).
 * BENCH_GRADE_NO_BATCH set: no two-core batch. BENCH_GRADE_DIGEST=1: a line per pearl with
 * the result's numbers in hexadecimal floating point (to check a speed change is bit for bit).
 * BENCH_GRADE_COMPARE="NAME=VALUE,..." also fits every pearl with those options on top of
 * the run's, next to its own fit (timed the same way, before it on every other pearl, so
 * that the machine's drift and warm caches fall on both), and prints that fit's medians, the
 * medians of the per-pearl ratios of this run's CPU time and evaluations over it, and its
 * gradable pearls and luster class right.
 * BENCH_GRADE_FIT="NAME=VALUE,..." sets the fitter's options (pearl_fit_options_parse: the
 * names of struct pearl_fit_options, as a rig's [grading] keys), for `make chart-grade`. */
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "bench_util.h"
#include "cli.h"
#include "grade_table.h"
#include "grader.h"
#include "jpeg_error.h"
#include "pearl_fit.h"
#include "render.h"
#include "render_geometry.h"
#include "rng.h"
#include "sensor_model.h"
#include "sim_radiance.h"
#include "sim_world.h"
#include "vision.h"

#define W 640
#define H 480
#define NPAT 4
#define MAXN 400
#define BATCH 10  /* pearls kept for the two-core batch */
/* config/sim.ini's backlight: channel 4, its silhouette step 1500 µs */
#define SILHOUETTE_CHANNEL 4
#define SILHOUETTE_EXPOSURE_US 1500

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

/* Frame value per unit radiance of an exposure (the sensor's responsivity over its full
 * well). */
static double frame_per_radiance_of(double exposure_us)
{
	return exposure_us * sensor.e_per_radiance_us / sensor.full_well_e;
}

/* BENCH_GRADE_DIGEST: every number of the result that grading reads, in hexadecimal
 * floating point, so that runs before and after a speed change can be compared bit for bit */
static void print_digest(int pearl, const struct pearl_fit_result *r)
{
	printf("  digest %3d %d %d %d %a %a %a %a %a", pearl, (int)r->status, r->blemish_count,
	       r->pixels, r->reduced_chi2, r->reduced_chi2_texture, r->rms_residual,
	       r->ln_roughness_stderr, r->blemish_zone_mm2);
	for (int k = 0; k < FIT_PARAM_COUNT; k++)
		printf(" %a %a", r->param[k].value, r->param[k].stderr_);
	printf("\n");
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
	rig.led_count = SILHOUETTE_CHANNEL; /* the LEDs: channels 0-3 */
	for (int k = 0; k < rig.led_count; k++) {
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
		rig.frame_per_radiance[p] = frame_per_radiance_of(pat_exposure_us[p]);
	}
	rig.noise_gain = 1.0 / sensor.full_well_e;
	rig.noise_floor = pow(sensor.read_noise_e / sensor.full_well_e, 2) +
			  1.0 / 12 / (max_dn * max_dn);
	rig.saturation_level = 0.999;
}

/* The sim camera's radiance of the seated pearl under pattern p (NPAT: the backlit
 * silhouette the station measures the outline in, config/sim.ini's "silhouette"). */
static int radiance(struct sim_radiance *scratch, const struct sim_pearl_truth *t,
		    const struct nacre_tables *tab, int p, struct image *rad)
{
	double power[HAL_MAX_CHANNELS] = { 0 };
	char err[256];
	int ret;

	if (p == NPAT)
		power[SILHOUETTE_CHANNEL] = 1;
	else
		memcpy(power, pat_drive[p], sizeof(pat_drive[p]));
	ret = sim_radiance_render(scratch, &geom, t, tab, power, W, H, rad, err, sizeof(err));
	if (ret)
		fprintf(stderr, "bench_grade: %s\n", err);
	return ret;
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

/* The frames of one pearl, perturbed, and the silhouette (frames[NPAT]); 0 or an error. */
/* The frames of pearl seq (NPAT patterns and the silhouette); under jpeg85 each pattern's
 * compression error into jerr[p], as evaluate's jpeg:85 gives the fit. */
static int make_frames(struct sim_radiance *scratch, const struct sim_pearl_truth *t,
		       const struct nacre_tables *tab, const char *perturb, uint64_t seq,
		       struct image *frames, struct jpeg_error *jerr)
{
	for (int p = 0; p <= NPAT; p++) {
		struct image rad = { 0 }, raw = { 0 };
		double frame_per_radiance = p < NPAT ? rig.frame_per_radiance[p] :
						frame_per_radiance_of(SILHOUETTE_EXPOSURE_US);
		int err = radiance(scratch, t, tab, p, &rad);

		if (err)
			return err;
		if (!strcmp(perturb, "blur"))
			blur_image(&rad, 1.5);
		memset(&frames[p], 0, sizeof(frames[p]));
		err = sensor_model_apply(&sensor, &rad,
					 frame_per_radiance * sensor.full_well_e /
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
		if (!strcmp(perturb, "jpeg85")) {
			err = grader_jpeg_roundtrip_error(&frames[p], 85, p < NPAT ? &jerr[p] : NULL);
			if (err)
				return err;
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
	double b_true, b_est, b_zone; /* visible blemish density: truth, estimate; usable zone */
	int b_seen, b_found;          /* true spots in the zone, spots found */
};

static void cross(const double a[3], const double b[3], double c[3])
{
	c[0] = a[1] * b[2] - a[2] * b[1];
	c[1] = a[2] * b[0] - a[0] * b[2];
	c[2] = a[0] * b[1] - a[1] * b[0];
}

static void unit(double v[3])
{
	double n = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);

	for (int k = 0; k < 3; k++)
		v[k] /= n;
}

/* The true spots of a pearl: how many have their centre in the zone (zone_deg about the
 * direction to the camera, as pearl_fit_visible_blemish_density counts them) and, when
 * printing, the full-frame pixel of every spot facing the camera within 80 degrees. */
static int true_spots(int index, const struct render_pearl *pearl, double zone_deg, int print)
{
	const struct render_camera *cam = &rig.camera;
	struct render_geometry g;
	double back[3], right[3], up[3], pitch = cam->sensor_width_mm / cam->width, (*c)[3];
	int n = render_blemish_count(pearl), seen = 0;

	if (n <= 0)
		return 0;
	c = malloc(sizeof(*c) * (size_t)n);
	if (!c)
		return 0;
	render_blemish_centres(pearl, n, c);
	render_geometry_init(&g, pearl);
	for (int k = 0; k < 3; k++)
		back[k] = cam->position_mm[k] - cam->target_mm[k];
	unit(back);
	cross(cam->up, back, right);
	unit(right);
	cross(back, right, up);
	for (int i = 0; i < n; i++) {
		float u[3] = { (float)c[i][0], (float)c[i][1], (float)c[i][2] }, gr[3];
		double r = render_geometry_radius(&g, u, gr), gu = 0, nl[3], p[3], nw[3], v[3], nv;
		double z, x, y;

		for (int k = 0; k < 3; k++)
			gu += gr[k] * c[i][k];
		for (int k = 0; k < 3; k++)
			nl[k] = c[i][k] - (gr[k] - gu * c[i][k]) / r;
		unit(nl);
		for (int k = 0; k < 3; k++) {
			p[k] = pearl->position_mm[k];
			nw[k] = 0;
			for (int j = 0; j < 3; j++) {
				p[k] += pearl->orientation[k][j] * r * c[i][j];
				nw[k] += pearl->orientation[k][j] * nl[j];
			}
			v[k] = cam->position_mm[k] - p[k];
		}
		unit(v);
		nv = nw[0] * v[0] + nw[1] * v[1] + nw[2] * v[2];
		seen += nv >= cos(zone_deg * M_PI / 180);
		if (!print || nv < cos(80 * M_PI / 180))
			continue;
		for (int k = 0; k < 3; k++)
			v[k] = p[k] - cam->position_mm[k];
		z = -(v[0] * back[0] + v[1] * back[1] + v[2] * back[2]);
		x = 0.5 * cam->width + cam->principal_offset_px[0] +
		    cam->focal_length_mm * (v[0] * right[0] + v[1] * right[1] + v[2] * right[2]) / z / pitch;
		y = 0.5 * cam->height + cam->principal_offset_px[1] -
		    cam->focal_length_mm * (v[0] * up[0] + v[1] * up[1] + v[2] * up[2]) / z / pitch;
		printf("truthspot %d %.2f %.2f %.4f\n", index, x, y, nv);
	}
	free(c);
	return seen;
}

static int surface_class(const struct grade_table *t, double density)
{
	int k = 0;

	while (k < t->surface_count - 1 && !(density <= t->surface[k].bound))
		k++;
	return k;
}

static int luster_class(double l)
{
	int k = (int)floor(l / 0.25);

	return k < 0 ? 0 : k > 3 ? 3 : k;
}

/* bench_grade's BENCH_GRADE_COMPARE fit of one pearl: its CPU time and evaluations. */
static int compared_fit(const struct nacre_bank *bank, const struct pearl_fit_input *in,
			const struct pearl_fit_options *bopt, int i, double *cpu_s,
			double *evaluations, struct pearl_fit_result *rb)
{
	double c0 = thread_cpu_s();

	if (pearl_fit(&rig, bank, in, bopt, rb)) {
		fprintf(stderr, "bench_grade: pearl %d: the compared fit failed\n", i);
		return 1;
	}
	*cpu_s = thread_cpu_s() - c0;
	*evaluations = rb->evaluations;
	return 0;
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
	static struct image frames[BATCH + 1][NPAT + 1];
	static struct jpeg_error jerr[BATCH + 1][NPAT];
	struct sim_radiance scratch;
	static struct sim_pearl_truth truth[MAXN];
	static struct pearl_fit_input input[BATCH + 1];
	char cache_buf[4096];
	const char *cache = cli_cache_dir(cache_buf, sizeof(cache_buf));
	double wall[MAXN], cpu[MAXN], t0, batch_s;
	int n_ok = 0, class_right = 0, ns = 0, nacre_count, nbatch;
	static struct grade_table gt;
	const char *gt_path = getenv("BENCH_GRADE_TABLE") ? getenv("BENCH_GRADE_TABLE") :
							     "config/grades.ini";
	char gt_err[512];
	int have_gt, spots_print = getenv("BENCH_GRADE_SPOTS") != NULL;
	struct pearl_fit_options fopt;
	const char *fit_env = getenv("BENCH_GRADE_FIT");
	const char *fit_list = fit_env && *fit_env ? fit_env : NULL;
	const char *base_env = getenv("BENCH_GRADE_COMPARE");
	const char *base_list = base_env && *base_env ? base_env : NULL;
	struct pearl_fit_options bopt;
	double base_cpu[MAXN], base_ev[MAXN], cpu_ratio[MAXN], ev_ratio[MAXN];
	int base_ok = 0, base_right = 0;

	if (count < 1 || count > MAXN) {
		fprintf(stderr, "bench_grade: COUNT must be 1..%d\n", MAXN);
		return 1;
	}
	have_gt = grade_table_load(gt_path, &gt, gt_err, sizeof(gt_err)) == 0;
	if (!have_gt)
		fprintf(stderr, "bench_grade: no surface classes (%s)\n", gt_err);
	pearl_fit_options_default(&fopt);
	if (fit_list) {
		char why[256];

		if (pearl_fit_options_parse(&fopt, fit_list, why, sizeof(why))) {
			fprintf(stderr, "bench_grade: BENCH_GRADE_FIT: %s\n", why);
			return 1;
		}
	}
	bopt = fopt;
	if (base_list) {
		char why[256];

		if (pearl_fit_options_parse(&bopt, base_list, why, sizeof(why))) {
			fprintf(stderr, "bench_grade: BENCH_GRADE_COMPARE: %s\n", why);
			return 1;
		}
	}
	sim_radiance_init(&scratch);
	sim_geometry_default(&geom);
	/* config/sim.ini's backlight panel on channel 4 (channels 0-3 the LEDs) */
	geom.led_count = SILHOUETTE_CHANNEL + 1;
	geom.backlight = true;
	geom.backlight_channel = SILHOUETTE_CHANNEL;
	sensor_model_default(&sensor);
	sensor.vignetting = 0.1;
	setup_rig();
	if (!strcmp(perturb, "jpeg85"))
		rig.noise_gain += GRADER_SRGB8_NOISE_GAIN; /* an 8-bit source, as grader.c's */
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
		struct pearl_fit_result r, rb;
		struct outcome *o = &out[i];
		struct image *fr = frames[i < BATCH ? i : BATCH];
		struct jpeg_error *je = jerr[i < BATCH ? i : BATCH];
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
		if (make_frames(&scratch, &truth[i], bank.tables[e], perturb, (uint64_t)i, fr, je)) {
			fprintf(stderr, "bench_grade: cannot make the frames\n");
			return 1;
		}
		memset(in, 0, sizeof(*in));
		in->frame_count = NPAT;
		for (int p = 0; p < NPAT; p++) {
			in->frames[p] = &fr[p];
			in->jpeg_error[p] = je[p].slope ? &je[p] : NULL;
		}
		/* the station's measurement in the silhouette (its threshold half the panel's
		 * level), as the rig takes it */
		vision_params_default(&vp);
		vp.mm_per_px = geom.sensor_width_mm / W * geom.camera_position_mm[2] /
			       geom.focal_length_mm;
		vp.polarity = VISION_DARK_ON_BRIGHT;
		vp.background_level = 0.5 * fmin(1, frame_per_radiance_of(SILHOUETTE_EXPOSURE_US));
		vision_measure(&fr[NPAT], &vp, &in->measurement);

		omp_set_num_threads(1);
		/* the compared fit first on every other pearl, so that neither has the
		 * other's warm caches throughout */
		if (base_list && i % 2 && compared_fit(&bank, in, &bopt, i, &base_cpu[i], &base_ev[i], &rb))
			return 1;
		c0 = thread_cpu_s();
		w0 = bench_now_s();
		if (pearl_fit(&rig, &bank, in, &fopt, &r)) {
			fprintf(stderr, "bench_grade: pearl %d: the fit failed\n", i);
			return 1;
		}
		o->wall_s = bench_now_s() - w0;
		o->cpu_s = thread_cpu_s() - c0;
		if (base_list && !(i % 2) &&
		    compared_fit(&bank, in, &bopt, i, &base_cpu[i], &base_ev[i], &rb))
			return 1;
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
		o->b_est = r.param[FIT_BLEMISH_DENSITY_PER_MM2].value;
		o->b_zone = r.blemish_zone_mm2;
		o->b_found = r.blemish_count;
		if (pearl_fit_visible_blemish_density(&rig, &truth[i].pearl, &o->b_true))
			o->b_true = NAN;
		o->b_seen = true_spots((int)(first + i), &truth[i].pearl, fopt.zone_deg, spots_print);
		wall[i] = o->wall_s;
		cpu[i] = o->cpu_s;
		if (base_list) {
			cpu_ratio[i] = o->cpu_s / base_cpu[i];
			ev_ratio[i] = (double)r.evaluations / rb.evaluations;
			if (rb.status == FIT_OK) {
				double l = log(rb.param[FIT_ROUGHNESS_M].value / 0.35) / log(1.0 / 7);

				base_ok++;
				base_right += luster_class(l) == luster_class(o->l_true);
			}
		}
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
		if (getenv("BENCH_GRADE_VERBOSE"))
			printf("  pearl %3d blemish true %.4f (%2d spots) est %.4f (%2d found in %5.1f mm2)  err %+.4f  class %d %d\n",
			       (int)(first + i), o->b_true, o->b_seen, o->b_est, o->b_found, o->b_zone,
			       o->b_est - o->b_true, have_gt ? surface_class(&gt, o->b_true) : -1,
			       have_gt ? surface_class(&gt, o->b_est) : -1);
		if (getenv("BENCH_GRADE_DIGEST"))
			print_digest((int)(first + i), &r);
		if (i >= BATCH) {
			for (int p = 0; p <= NPAT; p++)
				image_free(&fr[p]);
			for (int p = 0; p < NPAT; p++)
				jpeg_error_free(&je[p]);
		}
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

		pearl_fit(&rig, &bank, &input[i], &fopt, &r);
	}
	batch_s = bench_now_s() - t0;

	printf("grade fit: %d simulated pearls (config/sim.ini plan, 640 x 480, downsample %d), "
	       "perturbation %s%s%s\n", count, fopt.downsample, perturb,
	       fit_list ? ", fit options " : "", fit_list ? fit_list : "");
	printf("  one core, per pearl              median %8.1f ms wall, %8.1f ms CPU (aim <= 150 ms)\n",
	       1e3 * bench_median(wall, count), 1e3 * bench_median(cpu, count));
	{
		double ev[MAXN];

		for (int i = 0; i < count; i++)
			ev[i] = out[i].evaluations;
		printf("  model evaluations per pearl      median %5.0f\n", bench_median(ev, count));
	}
	if (base_list) {
		printf("  compared with (%s)\n", base_list);
		printf("    one core, per pearl            median %8.1f ms CPU, %5.0f evaluations\n",
		       1e3 * bench_median(base_cpu, count), bench_median(base_ev, count));
		printf("    this run over that one         median %8.3f CPU, %5.3f evaluations (per pearl)\n",
		       bench_median(cpu_ratio, count), bench_median(ev_ratio, count));
		printf("    gradable %d of %d, luster class right %d of %d\n", base_ok, count,
		       base_right, base_ok);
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
	{
		/* the blemish estimate on the gradable pearls (the population is not graded
		 * otherwise) */
		double ab[MAXN], sum = 0;
		int nb = 0, srf_right = 0, clean_n = 0, clean_fp = 0, clean_fp_spots = 0;

		for (int i = 0; i < count; i++) {
			double e = out[i].b_est - out[i].b_true;

			if (out[i].status != FIT_OK || !isfinite(e))
				continue;
			sum += e;
			ab[nb++] = fabs(e);
			if (have_gt)
				srf_right += surface_class(&gt, out[i].b_est) ==
					     surface_class(&gt, out[i].b_true);
			if (out[i].b_seen == 0) {
				clean_n++;
				clean_fp += out[i].b_found > 0;
				clean_fp_spots += out[i].b_found;
			}
		}
		if (nb) {
			double mean_abs = 0;

			for (int k = 0; k < nb; k++)
				mean_abs += ab[k];
			qsort(ab, (size_t)nb, sizeof(double), bench_compare_double);
			printf("  blemish density (%d gradable)  |error| mean %.4f, p95 %.4f /mm2, bias %+.4f\n",
			       nb, mean_abs / nb, ab[(int)ceil(0.95 * nb) - 1], sum / nb);
			if (have_gt)
				printf("            surface class right   %d of %d\n", srf_right, nb);
			printf("            no true spot in zone  %d pearls, %d with spots found (%d spots)\n",
			       clean_n, clean_fp, clean_fp_spots);
		}
	}
	for (int i = 0; i < (count < BATCH ? count : BATCH); i++) {
		for (int p = 0; p <= NPAT; p++)
			image_free(&frames[i][p]);
		for (int p = 0; p < NPAT; p++)
			jpeg_error_free(&jerr[i][p]);
	}
	sim_radiance_free(&scratch);
	for (int e = 0; e < bank.count; e++)
		nacre_tables_free(&bank_tables[e]);
	return 0;
}
