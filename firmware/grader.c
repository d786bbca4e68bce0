/* Grading on the rig (grader.h): the fit rig and bank from a rig config, one pearl graded
 * from its frames, the references' cross-check, JSON, and the robustness perturbations. */
#include "grader.h"

#include <errno.h>
#include <ini.h>
#include <math.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <time.h>

#include "cli.h"
#include "colour.h"
#include "illuminant.h"
#include "image.h"
#include "rng.h"
#include "sensor_model.h"
#include "sim_radiance.h"
#include "station.h"

#define SATURATION_LEVEL 0.999
/* the sim camera's clamps (sim/camera_sim.c), so the model sees what the sim applied */
#define SIM_EXPOSURE_US_MIN 1.0
#define SIM_EXPOSURE_US_MAX 1e7
#define SIM_GAIN_MIN 1.0
#define SIM_GAIN_MAX 64.0
#define PERTURB_SALT 0x70657274757262ull /* perturbation noise apart from the sensor's */

static double now_s(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static bool is_sim_camera(const struct rig_config *cfg)
{
	return !strcmp(cfg->camera.driver, "sim");
}

static void dir_of(const char *path, char *dir, size_t len)
{
	const char *slash = strrchr(path, '/');

	if (!slash)
		snprintf(dir, len, ".");
	else if (slash == path)
		snprintf(dir, len, "/");
	else
		snprintf(dir, len, "%.*s", (int)(slash - path), path);
}

/* ---- the fit rig ------------------------------------------------------------------------- */

void grader_noise_model(const struct camera_config *cam, double gain, double exposure_us,
			enum grader_source source, double *noise_gain, double *noise_floor)
{
	int bits = cam->bit_depth > 0 ? cam->bit_depth : 12;
	double full_well = cam->full_well_e > 0 ? cam->full_well_e : 10000.0;
	double scale = (double)((1u << bits) - 1u) - cam->black_level_dn; /* S: DN of full scale */
	double k = gain / full_well; /* frame value per electron */
	double dark_e = cam->dark_current_e_per_s * exposure_us * 1e-6;

	if (!(scale > 0))
		scale = 1;
	*noise_gain = k;
	*noise_floor = (cam->read_noise_e * cam->read_noise_e + dark_e) * k * k +
		       1.0 / (12.0 * scale * scale);
	if (source == GRADER_SOURCE_8BIT)
		*noise_gain += GRADER_SRGB8_NOISE_GAIN;
}

static double responsivity_per_us(const struct rig_config *cfg)
{
	if (cfg->grading.responsivity_per_us > 0)
		return cfg->grading.responsivity_per_us;
	if (is_sim_camera(cfg))
		return SENSOR_E_PER_RADIANCE_US /
		       (cfg->camera.full_well_e > 0 ? cfg->camera.full_well_e : 10000.0);
	return 0;
}

/* The exposure and gain the camera applies for a step (the sim clamps as camera_sim.c). */
static void step_exposure(const struct rig_config *cfg, const struct rig_step *step,
			  double *exposure_us, double *gain)
{
	*exposure_us = step->exposure_us;
	*gain = step->gain > 0 ? step->gain : 1.0;
	if (is_sim_camera(cfg)) {
		*exposure_us = fmin(fmax(*exposure_us, SIM_EXPOSURE_US_MIN), SIM_EXPOSURE_US_MAX);
		*gain = fmin(fmax(*gain, SIM_GAIN_MIN), SIM_GAIN_MAX);
	}
}

double grader_step_frame_per_radiance(const struct rig_config *cfg, int step)
{
	double exposure_us, gain;

	if (step < 0 || step >= cfg->step_count)
		return 0;
	step_exposure(cfg, &cfg->steps[step], &exposure_us, &gain);
	return exposure_us * gain * responsivity_per_us(cfg);
}

/* Whether light channel c is an LED the fitter models: not the backlight, some power. */
static bool fit_led(const struct rig_config *cfg, int c)
{
	return c != cfg->backlight_channel && c < cfg->geometry.led_count &&
	       cfg->geometry.leds[c].power > 0;
}

int grader_fit_rig_from_config(const struct rig_config *cfg, enum grader_source source,
			       struct pearl_fit_rig *rig, int *fit_step, int *led_channel,
			       char *err, size_t err_len)
{
	const struct sim_geometry *geo = &cfg->geometry;
	double resp = responsivity_per_us(cfg);
	int leds = 0, steps = 0;

	memset(rig, 0, sizeof(*rig));
	for (int s = 0; s < cfg->step_count; s++)
		if (!rig_config_pattern_is_silhouette(cfg, cfg->steps[s].pattern))
			steps++;
	for (int c = 0; c < geo->led_count; c++)
		if (fit_led(cfg, c))
			leds++;
	if (steps < 1) {
		snprintf(err, err_len, "%s: [plan] has no front-lit steps: grading fits the frames "
			 "of the plan's LED patterns", cfg->path);
		return -EINVAL;
	}
	if (steps > PEARL_FIT_MAX_PATTERNS) {
		snprintf(err, err_len, "%s: [plan] has %d front-lit steps; the fitter takes at "
			 "most %d", cfg->path, steps, PEARL_FIT_MAX_PATTERNS);
		return -EINVAL;
	}
	if (leds < 1 || leds > PEARL_FIT_MAX_LEDS) {
		snprintf(err, err_len, "%s: %d LEDs with power; the fitter models 1..%d "
			 "([geometry] led.N, led_power)", cfg->path, leds, PEARL_FIT_MAX_LEDS);
		return -EINVAL;
	}
	if (!(resp > 0)) {
		snprintf(err, err_len, "%s: [grading] responsivity_per_us is needed for a %s "
			 "camera (frame value per unit radiance per us at unity gain)", cfg->path,
			 cfg->camera.driver);
		return -EINVAL;
	}
	if (!(geo->focal_length_mm > 0) || !(geo->sensor_width_mm > 0)) {
		snprintf(err, err_len, "%s: [geometry] focal_length_mm and sensor_width_mm must be "
			 "> 0", cfg->path);
		return -EINVAL;
	}

	rig->camera.width = cfg->camera.width > 0 ? cfg->camera.width : 640;
	rig->camera.height = cfg->camera.height > 0 ? cfg->camera.height : 480;
	rig->camera.fill = 0.8;
	rig->camera.kind = RENDER_CAMERA_PINHOLE;
	rig->camera.focal_length_mm = geo->focal_length_mm;
	rig->camera.sensor_width_mm = geo->sensor_width_mm;
	memcpy(rig->camera.position_mm, geo->camera_position_mm, sizeof(rig->camera.position_mm));
	memcpy(rig->camera.target_mm, geo->camera_target_mm, sizeof(rig->camera.target_mm));
	memcpy(rig->camera.up, geo->camera_up, sizeof(rig->camera.up));

	/* the LEDs as sim/camera_sim.c renders them: a disc light each, full drive power */
	for (int c = 0; c < geo->led_count; c++) {
		struct render_light *l = &rig->leds[rig->led_count];

		if (!fit_led(cfg, c))
			continue;
		if (led_channel)
			led_channel[rig->led_count] = c;
		rig->led_count++;
		l->kind = RENDER_LIGHT_DISC;
		memcpy(l->position_mm, geo->leds[c].position_mm, sizeof(l->position_mm));
		l->radius_mm = geo->leds[c].radius_mm;
		l->power = geo->leds[c].power;
		l->spectrum = geo->leds[c].spectrum;
	}

	/* the front-lit steps in plan order; a silhouette is measured, not fitted */
	for (int s = 0; s < cfg->step_count; s++) {
		const struct rig_step *step = &cfg->steps[s];
		const struct rig_pattern *pat = &cfg->patterns[step->pattern];
		int k = rig->pattern_count;
		double exposure_us, gain, ng, nf;

		if (rig_config_pattern_is_silhouette(cfg, step->pattern))
			continue;
		if (fit_step)
			fit_step[k] = s;
		rig->pattern_count++;
		snprintf(rig->pattern_name[k], sizeof(rig->pattern_name[k]), "%s", pat->name);
		for (int j = 0, c = 0; c < geo->led_count; c++)
			if (fit_led(cfg, c))
				rig->drive[k][j++] = pat->power[c];
		step_exposure(cfg, step, &exposure_us, &gain);
		rig->frame_per_radiance[k] = exposure_us * gain * resp;
		grader_noise_model(&cfg->camera, gain, exposure_us, source, &ng, &nf);
		rig->noise_gain = fmax(rig->noise_gain, ng);
		rig->noise_floor = fmax(rig->noise_floor, nf);
	}
	rig->saturation_level = SATURATION_LEVEL;
	return 0;
}

void grader_bank_nacre(const struct rig_config *cfg, struct nacre *nacre)
{
	nacre_default(nacre);
	nacre->periods = cfg->grading.nacre_periods > 0 ? cfg->grading.nacre_periods :
			 cfg->population.nacre_periods > 0 ? cfg->population.nacre_periods :
							      SIM_NACRE_PERIODS;
}

/* mm per pixel of the pinhole at the seat (station.c's nominal scale). */
static double nominal_mm_per_px(const struct rig_config *cfg, int width)
{
	const struct sim_geometry *g = &cfg->geometry;
	double d2 = 0;

	for (int k = 0; k < 3; k++) {
		double d = g->camera_position_mm[k] - g->camera_target_mm[k];

		d2 += d * d;
	}
	return g->sensor_width_mm / width * sqrt(d2) / g->focal_length_mm;
}

static int build_bank(struct grader *g, const char *cache_dir, char *err, size_t err_len)
{
	const struct rig_config *cfg = g->cfg;
	const struct rig_grading *gr = &cfg->grading;
	struct nacre_table_spec spec;
	struct colour_weights cw;
	struct illuminant d65 = { .kind = ILLUMINANT_D65 };
	struct nacre nacre;
	double steps;
	int count, ret;

	if (gr->aragonite_nm_min > gr->aragonite_nm_max || !(gr->aragonite_nm_step > 0)) {
		snprintf(err, err_len, "%s: [grading] aragonite_nm_min %g > aragonite_nm_max %g "
			 "(or the step is not > 0)", cfg->path, gr->aragonite_nm_min,
			 gr->aragonite_nm_max);
		return -EINVAL;
	}
	steps = floor((gr->aragonite_nm_max - gr->aragonite_nm_min) / gr->aragonite_nm_step +
		      1e-9);
	if (steps + 1 > PEARL_FIT_MAX_BANK) {
		snprintf(err, err_len, "%s: [grading] aragonite_nm %g..%g in steps of %g makes %.0f "
			 "tables; the fitter takes at most %d (make the step larger)", cfg->path,
			 gr->aragonite_nm_min, gr->aragonite_nm_max, gr->aragonite_nm_step,
			 steps + 1, PEARL_FIT_MAX_BANK);
		return -EINVAL;
	}
	count = (int)steps + 1;
	grader_bank_nacre(cfg, &nacre);
	sim_table_spec(&spec);
	ret = colour_weights_init(&cw, &spec.grid, &d65);
	if (ret) {
		snprintf(err, err_len, "grader: colour weights: %s", strerror(-ret));
		return ret;
	}
	for (int k = 0; k < count; k++) {
		enum nacre_tables_source source;
		int store_error = 0;
		double xyz[3];

		nacre.aragonite_nm = gr->aragonite_nm_min + k * gr->aragonite_nm_step;
		ret = nacre_tables_get(&nacre, &spec, cache_dir, &g->tables[k], &source,
				       &store_error);
		if (ret) {
			snprintf(err, err_len, "%s: [grading] nacre tables for %g nm: %s", cfg->path,
				 nacre.aragonite_nm, strerror(-ret));
			if (ret != -ENOMEM)
				ret = -EINVAL;
			goto out_free;
		}
		g->bank.count = k + 1;
		g->bank.aragonite_nm[k] = nacre.aragonite_nm;
		g->bank.tables[k] = &g->tables[k];
		if (source != NACRE_TABLES_LOADED)
			g->tables_built++;
		colour_spectrum_to_xyz(&cw, g->tables[k].body, xyz); /* row 0: θ_v = 0 */
		colour_xyz_to_srgb_linear(xyz, g->body_rgb_normal[k]);
	}
	ret = 0;
out_free:
	colour_weights_free(&cw);
	return ret;
}

static int load_images(struct grader *g, char *err, size_t err_len)
{
	const struct rig_config *cfg = g->cfg;
	int w = g->rig.camera.width, h = g->rig.camera.height;
	char what[512];
	int ret;

	if (cfg->flat_field_path[0]) {
		ret = image_read_pfm(&g->flat_field, cfg->flat_field_path, what, sizeof(what));
		if (ret) {
			snprintf(err, err_len, "%s: flat field: %s (run pearlrig calibrate --white)",
				 cfg->calibration_loaded ? cfg->calibration_path : cfg->path, what);
			return -EINVAL;
		}
		if (g->flat_field.width != w || g->flat_field.height != h) {
			snprintf(err, err_len, "%s: flat field %s is %d x %d but the camera gives "
				 "%d x %d", cfg->calibration_loaded ? cfg->calibration_path :
				 cfg->path, cfg->flat_field_path, g->flat_field.width,
				 g->flat_field.height, w, h);
			return -EINVAL;
		}
		return 0;
	}
	if (g->sim_camera && cfg->camera.vignetting > 0) {
		struct sensor_model m;

		sensor_model_default(&m);
		m.vignetting = cfg->camera.vignetting;
		ret = image_init(&g->vignette_inverse, w, h, 1);
		if (ret) {
			snprintf(err, err_len, "grader: out of memory");
			return ret;
		}
		for (int y = 0; y < h; y++)
			for (int x = 0; x < w; x++)
				*image_at(&g->vignette_inverse, x, y) =
					(float)(1.0 / sensor_model_vignette(&m, w, h, x + 0.5,
									     y + 0.5));
	}
	return 0;
}

int grader_open(struct grader **out, const struct rig_config *cfg, const char *cache_dir,
		char *err, size_t err_len)
{
	struct grader *g = calloc(1, sizeof(*g));
	const struct rig_grading *gr = &cfg->grading;
	int ret;

	*out = NULL;
	if (!g) {
		snprintf(err, err_len, "grader: out of memory");
		return -ENOMEM;
	}
	g->cfg = cfg;
	g->sim_camera = is_sim_camera(cfg);
	ret = grader_fit_rig_from_config(cfg, GRADER_SOURCE_SENSOR, &g->rig, g->fit_step,
					 g->led_channel, err, err_len);
	if (!ret)
		ret = grader_fit_rig_from_config(cfg, GRADER_SOURCE_8BIT, &g->rig_8bit, NULL, NULL,
						 err, err_len);
	if (ret)
		goto out_close;

	if (gr->table_path[0]) {
		snprintf(g->table_path, sizeof(g->table_path), "%s", gr->table_path);
	} else {
		char dir[RIG_PATH_LEN];

		dir_of(cfg->path, dir, sizeof(dir));
		if (snprintf(g->table_path, sizeof(g->table_path), "%s/%s", dir,
			     GRADER_TABLE_FILE) >= (int)sizeof(g->table_path)) {
			snprintf(err, err_len, "%s: the grade table's path is too long", cfg->path);
			ret = -EINVAL;
			goto out_close;
		}
	}
	ret = grade_table_load(g->table_path, &g->table, err, err_len);
	if (ret) {
		if (ret != -ENOMEM && ret != -EINVAL) {
			/* a missing table: say where it was looked for and how to name another */
			size_t n = strlen(err);

			snprintf(err + n, err_len - n, " (the grade table: [grading] table = FILE in "
				 "%s, default %s beside it)", cfg->path, GRADER_TABLE_FILE);
			ret = -EINVAL;
		}
		goto out_close;
	}

	g->fit_options = gr->fit;
	if (cfg->grain_kappa > 0)
		g->fit_options.grain_kappa = cfg->grain_kappa;
	if (cfg->grain_kappa_sd > 0)
		g->fit_options.grain_kappa_sd = cfg->grain_kappa_sd;
	if (cfg->grain_kappa_jpeg_gain > 0)
		g->fit_options.grain_kappa_jpeg_gain = cfg->grain_kappa_jpeg_gain;
	if (cfg->grain_kappa_jpeg_onset > 0)
		g->fit_options.grain_kappa_jpeg_onset = cfg->grain_kappa_jpeg_onset;

	vision_params_default(&g->vision);
	g->mm_per_px_calibrated = cfg->mm_per_px > 0 ? cfg->mm_per_px : 0;
	g->vision.mm_per_px = g->mm_per_px_calibrated > 0 ?
				      g->mm_per_px_calibrated :
				      nominal_mm_per_px(cfg, g->rig.camera.width);

	for (int k = 0; k < g->rig.pattern_count; k++) {
		const double *power = cfg->patterns[cfg->steps[g->fit_step[k]].pattern].power;
		/* the enclosure as the sim camera lights it */
		double share = sim_radiance_enclosure_share(&cfg->geometry, power);

		for (int c = 0; c < 3; c++)
			g->background_rgb[k][c] = cfg->geometry.enclosure_rgb[c] * share *
						  g->rig.frame_per_radiance[k];
	}
	g->measure_fit_index = 0;
	for (int k = 0; k < g->rig.pattern_count; k++)
		if (g->fit_step[k] == cfg->colour_step)
			g->measure_fit_index = k;

	ret = load_images(g, err, err_len);
	if (ret)
		goto out_close;
	ret = build_bank(g, cache_dir, err, err_len);
	if (ret)
		goto out_close;
	*out = g;
	return 0;
out_close:
	grader_close(g);
	return ret;
}

void grader_close(struct grader *g)
{
	if (!g)
		return;
	for (int k = 0; k < g->bank.count; k++)
		nacre_tables_free(&g->tables[k]);
	image_free(&g->flat_field);
	image_free(&g->vignette_inverse);
	free(g);
}

/* ---- grade inputs -------------------------------------------------------------------------- */

void grader_body_rgb_normal(const struct grader *g, double aragonite_nm, double rgb[3])
{
	const struct nacre_bank *b = &g->bank;
	int k = 0;
	double t;

	if (b->count < 1) {
		rgb[0] = rgb[1] = rgb[2] = 0;
		return;
	}
	if (b->count == 1 || aragonite_nm <= b->aragonite_nm[0]) {
		memcpy(rgb, g->body_rgb_normal[0], 3 * sizeof(double));
		return;
	}
	if (aragonite_nm >= b->aragonite_nm[b->count - 1]) {
		memcpy(rgb, g->body_rgb_normal[b->count - 1], 3 * sizeof(double));
		return;
	}
	while (k + 2 < b->count && b->aragonite_nm[k + 1] <= aragonite_nm)
		k++;
	t = (aragonite_nm - b->aragonite_nm[k]) / (b->aragonite_nm[k + 1] - b->aragonite_nm[k]);
	for (int c = 0; c < 3; c++)
		rgb[c] = (1 - t) * g->body_rgb_normal[k][c] + t * g->body_rgb_normal[k + 1][c];
}

void grader_inputs_from_fit(const struct grader *g, const struct pearl_fit_result *fit,
			    enum pearl_shape_class shape, struct grade_inputs *in)
{
	double body[3];

	memset(in, 0, sizeof(*in));
	in->diameter_mm = fit->param[FIT_DIAMETER_MM].value;
	in->shape = shape;
	in->albedo_rgb[0] = fit->param[FIT_ALBEDO_R].value;
	in->albedo_rgb[1] = fit->param[FIT_ALBEDO_G].value;
	in->albedo_rgb[2] = fit->param[FIT_ALBEDO_B].value;
	grader_body_rgb_normal(g, fit->param[FIT_ARAGONITE_NM].value, body);
	for (int c = 0; c < 3; c++)
		in->interference_rgb[c] = fit->param[FIT_INTERFERENCE_STRENGTH].value * body[c];
	in->roughness_m = fit->param[FIT_ROUGHNESS_M].value;
	in->blemish_density_per_mm2 = fit->param[FIT_BLEMISH_DENSITY_PER_MM2].value;
}

/* A spheroid's axis ratio r (polar over equatorial); 1 for a sphere */
static double pearl_axis_ratio(const struct render_pearl *p)
{
	return p->shape != RENDER_SHAPE_SPHERE && p->axis_ratio > 0 ? p->axis_ratio : 1.0;
}

/* min(r, 1/r) of its axis ratio r */
static double pearl_roundness(const struct render_pearl *p)
{
	double r = pearl_axis_ratio(p);

	return r < 1 ? r : 1 / r;
}

/* A drop whose taper is below this is graded as its spheroid: half the least taper the sim's
 * feeder makes (0.1), and above what the fit takes on a spheroid (test_drop_taper) */
#define DROP_TAPER_MIN 0.05

enum pearl_shape_class grader_pearl_shape(const struct render_pearl *p)
{
	double roundness = pearl_roundness(p);

	if (p->shape == RENDER_SHAPE_DROP && !(fabs(p->taper) >= DROP_TAPER_MIN))
		return roundness >= 0.98 ? SHAPE_ROUND : roundness >= 0.94 ? SHAPE_NEAR_ROUND :
		       p->axis_ratio > 1 ? SHAPE_OVAL : SHAPE_BUTTON;
	if (p->shape == RENDER_SHAPE_BAROQUE)
		return p->relief_amplitude >= 0.2 ? SHAPE_BAROQUE : SHAPE_SEMI_BAROQUE;
	if (p->shape == RENDER_SHAPE_SPHERE || roundness >= 0.98)
		return SHAPE_ROUND;
	if (roundness >= 0.94)
		return SHAPE_NEAR_ROUND;
	switch (p->shape) {
	case RENDER_SHAPE_OVAL:
		return SHAPE_OVAL;
	case RENDER_SHAPE_BUTTON:
		return SHAPE_BUTTON;
	default:
		return SHAPE_DROP;
	}
}

enum pearl_shape_class grader_graded_shape(enum pearl_shape_class measured,
					   const struct render_pearl *fitted)
{
	if (measured == SHAPE_SEMI_BAROQUE || measured == SHAPE_BAROQUE)
		return measured;
	return grader_pearl_shape(fitted);
}

int grader_truth_inputs(const struct grader *g, const struct sim_pearl_truth *truth,
			struct grade_inputs *in)
{
	const struct render_pearl *p = &truth->pearl;
	double body[3], density = 0;
	int ret;

	memset(in, 0, sizeof(*in));
	in->diameter_mm = p->diameter_mm;
	in->shape = grader_pearl_shape(p);
	for (int c = 0; c < 3; c++)
		in->albedo_rgb[c] = p->body_rgb[c] * p->diffuse_strength;
	grader_body_rgb_normal(g, truth->nacre.aragonite_nm, body);
	for (int c = 0; c < 3; c++)
		in->interference_rgb[c] = p->interference_strength * body[c];
	in->roughness_m = p->roughness_m;
	ret = pearl_fit_visible_blemish_density(&g->rig, p, &density);
	if (ret)
		return ret;
	in->blemish_density_per_mm2 = density;
	return 0;
}

/* ---- grading one pearl --------------------------------------------------------------------- */

static bool fit_ran(enum pearl_fit_status s)
{
	return s == FIT_OK || s == FIT_HIGH_RESIDUAL || s == FIT_NOT_IDENTIFIABLE;
}

int grader_grade_frames(const struct grader *g, const struct image *const *frames,
			int frame_count, enum grader_source source,
			const struct pearl_measurement *m, const struct grader_references *refs,
			struct grader_result *out)
{
	return grader_grade_frames_jpeg(g, frames, NULL, frame_count, source, m, refs, out);
}

int grader_grade_frames_jpeg(const struct grader *g, const struct image *const *frames,
			     const struct jpeg_error *const *jpeg, int frame_count,
			     enum grader_source source, const struct pearl_measurement *m,
			     const struct grader_references *refs, struct grader_result *out)
{
	const struct rig_config *cfg = g->cfg;
	struct camera_frame work[RIG_MAX_STEPS];
	struct jpeg_error jwork[RIG_MAX_STEPS];
	struct pearl_fit_input input;
	int w = g->rig.camera.width, h = g->rig.camera.height, copies = 0, ret = 0;
	double t0 = now_s();

	memset(out, 0, sizeof(*out));
	memset(work, 0, sizeof(work));
	out->refs.nearest_any = -1;
	if (frame_count != cfg->step_count) {
		snprintf(out->reason, sizeof(out->reason), "%d frames for a plan of %d steps",
			 frame_count, cfg->step_count);
		return -EINVAL;
	}
	for (int i = 0; i < frame_count; i++) {
		const struct image *f = frames[i];

		if (!f || !f->pixels || f->width != w || f->height != h || f->channels < 3) {
			snprintf(out->reason, sizeof(out->reason), "the %s frame is %d x %d x %d, "
				 "the camera gives %d x %d RGB",
				 cfg->patterns[cfg->steps[i].pattern].name, f ? f->width : 0,
				 f ? f->height : 0, f ? f->channels : 0, w, h);
			return -EINVAL;
		}
	}
	/* the frames as the station measures them; copies only when the sim's own vignetting
	 * is to be divided out (the caller's frames are never changed) */
	for (int i = 0; i < frame_count; i++) {
		if (!g->vignette_inverse.pixels) {
			work[i].rgb = *frames[i]; /* shares the pixels: read only below */
			continue;
		}
		ret = image_init(&work[i].rgb, w, h, frames[i]->channels);
		if (ret)
			goto out_free;
		copies++;
		memcpy(work[i].rgb.pixels, frames[i]->pixels,
		       sizeof(float) * (size_t)w * h * frames[i]->channels);
		vision_apply_flat_field(&work[i].rgb, &g->vignette_inverse);
	}

	if (m) {
		out->measurement = *m;
	} else {
		struct vision_params params = g->vision;
		char why[256] = "";
		bool outline_ok;

		/* a silhouette without its backlight says nothing of the pearl */
		ret = station_outline_params(cfg, &work[cfg->measure_step].rgb, &params, why,
					     sizeof(why));
		outline_ok = !ret;
		if (outline_ok)
			ret = station_measure(cfg, NULL, &g->vision, work, &out->measurement, why,
					      sizeof(why));
		if (ret == -ENOMEM)
			goto out_free;
		if (ret && (!outline_ok || ret != -ENOENT ||
			    (out->measurement.pearl_count == 1 && !out->measurement.touches_edge))) {
			/* the vision failed, or the backlight was not seen: nothing to fit */
			snprintf(out->status_name, sizeof(out->status_name), "%s",
				 pearl_fit_status_name(FIT_BAD_INPUT));
			snprintf(out->reason, sizeof(out->reason), "%s: %s", out->status_name, why);
			ret = 0;
			goto out_free;
		}
		ret = 0; /* no pearl, several, cut by the edge: the fitter names it */
	}
	out->measured = true;

	memset(&input, 0, sizeof(input));
	input.frame_count = g->rig.pattern_count;
	for (int k = 0; k < g->rig.pattern_count; k++)
		input.frames[k] = &work[g->fit_step[k]].rgb;
	input.measurement = out->measurement;
	input.measure_frame = g->measure_fit_index;
	input.mm_per_px = g->mm_per_px_calibrated;
	for (int k = 0; jpeg && k < g->rig.pattern_count; k++) {
		const struct jpeg_error *je = jpeg[g->fit_step[k]];

		if (!je || !je->slope)
			continue;
		if (je->width != w || je->height != h) {
			snprintf(out->reason, sizeof(out->reason), "the %s frame's JPEG error is "
				 "%d x %d, the frame %d x %d",
				 cfg->patterns[cfg->steps[g->fit_step[k]].pattern].name, je->width,
				 je->height, w, h);
			ret = -EINVAL;
			goto out_free;
		}
		/* a shallow copy that knows the vignetting divided out above */
		jwork[k] = *je;
		if (g->vignette_inverse.pixels) {
			jwork[k].gain = g->vignette_inverse.pixels;
			jwork[k].gain_channels = g->vignette_inverse.channels;
		}
		input.jpeg_error[k] = &jwork[k];
	}
	ret = pearl_fit(source == GRADER_SOURCE_8BIT ? &g->rig_8bit : &g->rig, &g->bank, &input,
			&g->fit_options, &out->fit);
	if (ret) {
		/* the frames passed the checks above: a refusal is the fitter's fault (-EIO) */
		snprintf(out->reason, sizeof(out->reason), "the fitter failed: %s", strerror(-ret));
		if (ret != -ENOMEM)
			ret = -EIO;
		goto out_free;
	}
	snprintf(out->status_name, sizeof(out->status_name), "%s",
		 pearl_fit_status_name(out->fit.status));
	out->fitted = fit_ran(out->fit.status);
	if (out->fitted) {
		double m_rough = out->fit.param[FIT_ROUGHNESS_M].value;

		grader_inputs_from_fit(g, &out->fit,
				       grader_graded_shape(out->measurement.shape, &out->fit.pearl),
				       &out->inputs);
		out->ln_m_stderr = m_rough > 0 ? out->fit.param[FIT_ROUGHNESS_M].stderr_ / m_rough :
						 INFINITY;
	}
	if (out->fit.status == FIT_OK) {
		out->graded = true;
		grade_classify(&g->table, &out->inputs, &out->grade);
		out->confidence = grade_confidence(
			&g->table, &out->inputs, out->ln_m_stderr,
			out->fit.param[FIT_BLEMISH_DENSITY_PER_MM2].stderr_);
		if (refs)
			grader_check_references(g, refs, out);
	} else {
		snprintf(out->reason, sizeof(out->reason), "%s: %s", out->status_name,
			 out->fit.reason[0] ? out->fit.reason : "(no detail)");
	}
out_free:
	for (int i = 0; i < copies; i++)
		image_free(&work[i].rgb);
	out->seconds = now_s() - t0;
	return ret;
}

int grader_station_grade(const struct grader *g, const struct camera_frame *frames,
			 int frame_count, const struct pearl_measurement *m,
			 struct grader_result *result, struct store_pearl *row, char *json,
			 size_t json_len)
{
	const struct image *imgs[RIG_MAX_STEPS];
	FILE *f;
	int ret;

	if (frame_count < 1 || frame_count > RIG_MAX_STEPS)
		return -EINVAL;
	for (int i = 0; i < frame_count; i++)
		imgs[i] = &frames[i].rgb;
	ret = grader_grade_frames(g, imgs, frame_count, GRADER_SOURCE_SENSOR, m, NULL, result);
	if (ret)
		return ret;
	row->graded = true;
	row->grade_ok = result->graded;
	row->grade = result->graded ? g->table.grade[result->grade.grade].name : NULL;
	row->grade_reason = result->graded ? NULL : result->reason;
	row->size_mm = result->grade.size_mm;
	row->luster = result->graded ? g->table.luster[result->grade.luster].name : NULL;
	row->surface = result->graded ? g->table.surface[result->grade.surface].name : NULL;
	row->body_colour = result->graded ? result->grade.body_colour : NULL;
	row->overtone = result->graded ? result->grade.overtone : NULL;
	row->grade_confidence = result->confidence;
	row->fit_diameter_mm = result->fitted ? result->fit.param[FIT_DIAMETER_MM].value : NAN;
	row->fit_aragonite_nm = result->fitted ? result->fit.param[FIT_ARAGONITE_NM].value : NAN;
	row->fit_roughness_m = result->fitted ? result->fit.param[FIT_ROUGHNESS_M].value : NAN;
	row->fit_blemish_density_per_mm2 =
		result->fitted ? result->fit.param[FIT_BLEMISH_DENSITY_PER_MM2].value : NAN;
	row->fit_reduced_chi2 = result->fitted ? result->fit.reduced_chi2 : NAN;
	row->grading_json = NULL;
	if (json && json_len > 1) {
		f = fmemopen(json, json_len, "w");
		if (f) {
			grader_print_json(f, g, result, NULL);
			/* a result too long for the buffer is not stored half-written */
			if (fflush(f) == 0 && ftell(f) < (long)json_len - 1) {
				fclose(f);
				row->grading_json = json;
			} else {
				fclose(f);
			}
		}
	}
	if (!result->graded && row->status == STORE_DONE) {
		row->status = STORE_UNGRADABLE;
		row->reason = result->reason;
	}
	return 0;
}

/* ---- references ---------------------------------------------------------------------------- */

void grader_check_references(const struct grader *g, const struct grader_references *refs,
			     struct grader_result *r)
{
	double ln_m = log(r->inputs.roughness_m), b = r->inputs.blemish_density_per_mm2;
	double s_lnm = fmax(r->ln_m_stderr, GRADER_REF_MIN_STDERR_LN_M);
	double s_b = fmax(r->fit.param[FIT_BLEMISH_DENSITY_PER_MM2].stderr_,
			  GRADER_REF_MIN_STDERR_BLEMISH);
	double best = INFINITY;

	r->refs.done = true;
	r->refs.nearest_any = -1;
	for (int k = 0; k < GRADE_MAX_GRADES; k++) {
		r->refs.nearest[k] = -1;
		r->refs.distance[k] = INFINITY;
	}
	if (!(r->inputs.roughness_m > 0))
		return;
	for (int i = 0; i < refs->count; i++) {
		const struct grader_reference *ref = &refs->ref[i];
		double s1, s2, d;

		if (!ref->fitted || ref->grade < 0 || ref->grade >= g->table.grade_count)
			continue;
		s1 = fmax(ref->ln_m_stderr, GRADER_REF_MIN_STDERR_LN_M);
		s2 = fmax(ref->blemish_stderr, GRADER_REF_MIN_STDERR_BLEMISH);
		d = sqrt((ln_m - ref->ln_m) * (ln_m - ref->ln_m) / (s_lnm * s_lnm + s1 * s1) +
			 (b - ref->blemish) * (b - ref->blemish) / (s_b * s_b + s2 * s2));
		if (d < r->refs.distance[ref->grade]) {
			r->refs.distance[ref->grade] = d;
			r->refs.nearest[ref->grade] = i;
		}
		if (d < best) {
			best = d;
			r->refs.nearest_any = i;
		}
	}
	r->refs.disagreement = r->refs.nearest_any >= 0 &&
			       refs->ref[r->refs.nearest_any].grade != r->grade.grade;
}

struct refs_parse {
	const struct grader *g;
	struct grader_references *refs;
	FILE *file;
	int line;
	char *err;
	size_t err_len;
	bool failed, have_header;
	int current;          /* reference being read, -1 = none */
	char section[128];
	unsigned have[GRADER_MAX_REFERENCES]; /* bits: which required keys were seen */
	int first_line[GRADER_MAX_REFERENCES];
};

enum { HAVE_GRADE = 1, HAVE_STATUS = 2, HAVE_LNM = 4, HAVE_LNM_SE = 8, HAVE_B = 16,
       HAVE_B_SE = 32 };

static char *refs_read_line(char *str, int num, void *stream)
{
	struct refs_parse *p = stream;
	char *s = fgets(str, num, p->file);

	if (s) {
		p->line++;
		/* inih reports keys only: the header is seen here, even with no keys under it */
		if (!strncmp(s, "[references]", 12))
			p->have_header = true;
	}
	return s;
}

static int refs_fail(struct refs_parse *p, const char *fmt, ...)
	__attribute__((format(printf, 2, 3)));

static int refs_fail(struct refs_parse *p, const char *fmt, ...)
{
	va_list ap;
	int n;

	if (p->failed)
		return 0;
	p->failed = true;
	n = snprintf(p->err, p->err_len, "%s:%d: ", p->refs->path, p->line);
	if (n >= 0 && (size_t)n < p->err_len) {
		va_start(ap, fmt);
		vsnprintf(p->err + n, p->err_len - (size_t)n, fmt, ap);
		va_end(ap);
	}
	return 0;
}

static int refs_number(struct refs_parse *p, const char *name, const char *value, double *out)
{
	char *end;

	errno = 0;
	*out = strtod(value, &end);
	if (end == value || *end || errno || !isfinite(*out))
		return refs_fail(p, "%s = '%s' is not a number", name, value);
	return 1;
}

static int refs_key(void *user, const char *section, const char *name, const char *value)
{
	struct refs_parse *p = user;
	struct grader_reference *ref;

	if (p->failed)
		return 0;
	if (!strcmp(section, "references")) {
		p->have_header = true;
		return 1; /* rig, table, count: informative */
	}
	if (strncmp(section, "reference ", 10))
		return refs_fail(p, "unknown section [%s] (want [references] and "
				 "[reference NAME])", section);
	if (strcmp(section, p->section)) {
		if (p->refs->count == GRADER_MAX_REFERENCES)
			return refs_fail(p, "more than %d references", GRADER_MAX_REFERENCES);
		snprintf(p->section, sizeof(p->section), "%s", section);
		p->current = p->refs->count++;
		ref = &p->refs->ref[p->current];
		memset(ref, 0, sizeof(*ref));
		ref->grade = -1;
		snprintf(ref->name, sizeof(ref->name), "%s", section + 10);
		p->first_line[p->current] = p->line;
	}
	ref = &p->refs->ref[p->current];
	if (!strcmp(name, "grade")) {
		for (int k = 0; k < p->g->table.grade_count; k++)
			if (!strcmp(p->g->table.grade[k].name, value))
				ref->grade = k;
		if (ref->grade < 0)
			return refs_fail(p, "grade '%s' is not in the grade table %s (written "
					 "with another table? run pearlrig references again)",
					 value, p->g->table_path);
		p->have[p->current] |= HAVE_GRADE;
		return 1;
	}
	if (!strcmp(name, "status")) {
		if (strcmp(value, "graded") && strcmp(value, "ungradable"))
			return refs_fail(p, "status = '%s' is not graded or ungradable", value);
		ref->fitted = !strcmp(value, "graded");
		p->have[p->current] |= HAVE_STATUS;
		return 1;
	}
	if (!strcmp(name, "fitted_ln_m")) {
		p->have[p->current] |= HAVE_LNM;
		return refs_number(p, name, value, &ref->ln_m);
	}
	if (!strcmp(name, "fitted_ln_m_stderr")) {
		p->have[p->current] |= HAVE_LNM_SE;
		return refs_number(p, name, value, &ref->ln_m_stderr);
	}
	if (!strcmp(name, "fitted_blemish_density_per_mm2")) {
		p->have[p->current] |= HAVE_B;
		return refs_number(p, name, value, &ref->blemish);
	}
	if (!strcmp(name, "fitted_blemish_density_per_mm2_stderr")) {
		p->have[p->current] |= HAVE_B_SE;
		return refs_number(p, name, value, &ref->blemish_stderr);
	}
	return 1; /* the rendered parameters and the other fitted ones: for people */
}

int grader_references_load(const struct grader *g, const char *dir,
			   struct grader_references *refs, char *err, size_t err_len)
{
	struct refs_parse p = { .g = g, .refs = refs, .err = err, .err_len = err_len,
				.current = -1 };
	int line, ret;

	memset(refs, 0, sizeof(*refs));
	if (snprintf(refs->path, sizeof(refs->path), "%s/%s", dir, GRADER_REFERENCES_FILE) >=
	    (int)sizeof(refs->path)) {
		snprintf(err, err_len, "%s: path too long", dir);
		return -ENAMETOOLONG;
	}
	p.file = fopen(refs->path, "r");
	if (!p.file) {
		ret = -errno;
		snprintf(err, err_len, "%s: %s (write it with pearlrig references --out %s)",
			 refs->path, strerror(errno), dir);
		return ret;
	}
	line = ini_parse_stream(refs_read_line, &p, refs_key, &p);
	fclose(p.file);
	if (line < 0) {
		snprintf(err, err_len, "%s: out of memory", refs->path);
		return -ENOMEM;
	}
	if (line > 0 && !p.failed) {
		p.line = line;
		refs_fail(&p, "not 'key = value', '[section]' or a comment");
	}
	if (p.failed)
		return -EINVAL;
	if (!p.have_header) {
		snprintf(err, err_len, "%s: no [references] section: not written by pearlrig "
			 "references", refs->path);
		return -EINVAL;
	}
	for (int i = 0; i < refs->count; i++) {
		unsigned need = HAVE_GRADE | HAVE_STATUS;

		if (refs->ref[i].fitted)
			need |= HAVE_LNM | HAVE_LNM_SE | HAVE_B | HAVE_B_SE;
		if ((p.have[i] & need) != need) {
			snprintf(err, err_len, "%s:%d: [reference %s] lacks %s", refs->path,
				 p.first_line[i], refs->ref[i].name,
				 !(p.have[i] & HAVE_GRADE) ? "grade" :
				 !(p.have[i] & HAVE_STATUS) ? "status" :
				 !(p.have[i] & HAVE_LNM) ? "fitted_ln_m" :
				 !(p.have[i] & HAVE_LNM_SE) ? "fitted_ln_m_stderr" :
				 !(p.have[i] & HAVE_B) ? "fitted_blemish_density_per_mm2" :
				 "fitted_blemish_density_per_mm2_stderr");
			return -EINVAL;
		}
	}
	if (refs->count == 0) {
		snprintf(err, err_len, "%s: no [reference NAME] sections", refs->path);
		return -EINVAL;
	}
	return 0;
}

/* ---- JSON ---------------------------------------------------------------------------------- */

static void json_vec3(FILE *f, const double v[3])
{
	fputc('[', f);
	for (int c = 0; c < 3; c++) {
		if (c)
			fputc(',', f);
		cli_json_number(f, v[c]);
	}
	fputc(']', f);
}

/* A colour factor: its name and the L*, C*ab, h (degrees) behind it, and the linear RGB. */
static void json_colour(FILE *f, const char *name, const double lch[3], const double rgb[3])
{
	fputs("{\"class\":", f);
	cli_json_string(f, name);
	fputs(",\"score\":{\"lightness\":", f);
	cli_json_number(f, lch[0]);
	fputs(",\"chroma\":", f);
	cli_json_number(f, lch[1]);
	fputs(",\"hue_deg\":", f);
	cli_json_number(f, lch[2]);
	fputs("},\"rgb_linear\":", f);
	json_vec3(f, rgb);
	fputc('}', f);
}

void grader_print_json(FILE *f, const struct grader *g, const struct grader_result *r,
		       const struct grader_references *refs)
{
	const struct grade_table *t = &g->table;
	const struct pearl_measurement *m = &r->measurement;

	fprintf(f, "{\"status\":\"%s\",\"reason\":", r->graded ? "graded" : "ungradable");
	cli_json_string(f, r->graded ? NULL : r->reason);
	fputs(",\"fit_status\":", f);
	cli_json_string(f, r->status_name[0] ? r->status_name : NULL);
	fputs(",\"grade\":", f);
	cli_json_string(f, r->graded ? t->grade[r->grade.grade].name : NULL);
	fputs(",\"confidence\":", f);
	if (r->graded)
		cli_json_number(f, r->confidence);
	else
		fputs("null", f);
	fputs(",\"factors\":", f);
	if (r->graded) {
		fputs("{\"size\":{\"class_mm\":", f);
		cli_json_number(f, r->grade.size_mm);
		fputs(",\"score\":", f);
		cli_json_number(f, r->inputs.diameter_mm);
		fputs(",\"step_mm\":", f);
		cli_json_number(f, t->size_step_mm);
		fputs("},\"shape\":{\"class\":", f);
		cli_json_string(f, vision_shape_name(r->grade.shape));
		fputs(",\"score\":", f);
		cli_json_number(f, pearl_roundness(&r->fit.pearl));
		fputs(",\"axis_ratio\":", f);
		cli_json_number(f, pearl_axis_ratio(&r->fit.pearl));
		fputs(",\"axis_out_of_image_plane_deg\":", f);
		cli_json_number(f, r->fit.axis_out_of_plane_deg);
		fputs("},\"body_colour\":", f);
		json_colour(f, r->grade.body_colour, r->grade.body_lch, r->inputs.albedo_rgb);
		fputs(",\"overtone\":", f);
		json_colour(f, r->grade.overtone, r->grade.overtone_lch,
			    r->inputs.interference_rgb);
		fputs(",\"luster\":{\"class\":", f);
		cli_json_string(f, t->luster[r->grade.luster].name);
		fputs(",\"score\":", f);
		cli_json_number(f, r->grade.luster_margin);
		fputs(",\"roughness_m\":", f);
		cli_json_number(f, r->inputs.roughness_m);
		fputs(",\"ln_roughness_stderr\":", f);
		cli_json_number(f, r->ln_m_stderr);
		fputs("},\"surface\":{\"class\":", f);
		cli_json_string(f, t->surface[r->grade.surface].name);
		fputs(",\"score\":", f);
		cli_json_number(f, r->grade.surface_margin);
		fputs(",\"blemish_density_per_mm2\":", f);
		cli_json_number(f, r->inputs.blemish_density_per_mm2);
		fputs("}}", f);
	} else {
		fputs("null", f);
	}
	fputs(",\"parameters\":", f);
	if (r->fitted) {
		fputc('{', f);
		for (int i = 0; i < FIT_PARAM_COUNT; i++) {
			const struct pearl_fit_param *p = &r->fit.param[i];

			fprintf(f, "%s\"%s\":{\"value\":", i ? "," : "",
				pearl_fit_param_name((enum pearl_fit_param_id)i));
			cli_json_number(f, p->value);
			fputs(",\"stderr\":", f);
			cli_json_number(f, p->stderr_);
			fprintf(f, ",\"identifiable\":%s}", p->identifiable ? "true" : "false");
		}
		fputs("},\"residual\":{\"reduced_chi2\":", f);
		cli_json_number(f, r->fit.reduced_chi2);
		fputs(",\"rms\":", f);
		cli_json_number(f, r->fit.rms_residual);
		fprintf(f, ",\"pixels\":%d,\"evaluations\":%d}", r->fit.pixels, r->fit.evaluations);
	} else {
		fputs("null,\"residual\":null", f);
	}
	fputs(",\"measurement\":", f);
	if (r->measured) {
		fprintf(f, "{\"pearl_count\":%d,\"touches_edge\":%s,\"centre_px\":[", m->pearl_count,
			m->touches_edge ? "true" : "false");
		cli_json_number(f, m->centre_px[0]);
		fputc(',', f);
		cli_json_number(f, m->centre_px[1]);
		fputs("],\"diameter_mm\":", f);
		cli_json_number(f, m->diameter_mm);
		fputs(",\"roundness\":", f);
		cli_json_number(f, m->roundness);
		fputs(",\"shape\":", f);
		cli_json_string(f, vision_shape_name(m->shape));
		fputs(",\"saturated_fraction\":", f);
		cli_json_number(f, m->saturated_fraction);
		fputs(",\"sharpness\":", f);
		cli_json_number(f, m->sharpness);
		fputc('}', f);
	} else {
		fputs("null", f);
	}
	fputs(",\"references\":", f);
	if (refs && r->refs.done) {
		fputs("{\"file\":", f);
		cli_json_string(f, refs->path);
		fputs(",\"grades\":[", f);
		for (int k = 0, n = 0; k < t->grade_count; k++) {
			int i = r->refs.nearest[k];

			if (i < 0)
				continue;
			fprintf(f, "%s{\"grade\":", n++ ? "," : "");
			cli_json_string(f, t->grade[k].name);
			fputs(",\"nearest\":", f);
			cli_json_string(f, refs->ref[i].name);
			fputs(",\"distance\":", f);
			cli_json_number(f, r->refs.distance[k]);
			fputc('}', f);
		}
		fputs("],\"nearest\":", f);
		if (r->refs.nearest_any >= 0) {
			const struct grader_reference *ref = &refs->ref[r->refs.nearest_any];

			cli_json_string(f, ref->name);
			fputs(",\"nearest_grade\":", f);
			cli_json_string(f, t->grade[ref->grade].name);
			fputs(",\"distance\":", f);
			cli_json_number(f, r->refs.distance[ref->grade]);
		} else {
			fputs("null,\"nearest_grade\":null,\"distance\":null", f);
		}
		fprintf(f, ",\"disagreement\":%s}", r->refs.disagreement ? "true" : "false");
	} else {
		fputs("null", f);
	}
	fputs(",\"seconds\":", f);
	cli_json_number(f, r->seconds);
	fputc('}', f);
}

/* ---- perturbations ------------------------------------------------------------------------- */

void grader_perturb_default(struct grader_perturb *p)
{
	memset(p, 0, sizeof(*p));
	p->noise_factor = 1;
	p->cast[0] = p->cast[1] = p->cast[2] = 1;
}

bool grader_perturb_any_image(const struct grader_perturb *p)
{
	return p->jpeg_quality > 0 || p->defocus_px > 0 || p->noise_factor != 1 ||
	       p->cast[0] != 1 || p->cast[1] != 1 || p->cast[2] != 1;
}

static int parse_num(const char *text, double min, double max, double *out)
{
	char *end;

	errno = 0;
	*out = strtod(text, &end);
	return end != text && *end == '\0' && !errno && *out >= min && *out <= max ? 0 : -EINVAL;
}

int grader_perturb_parse(const char *text, struct grader_perturb *p, char *err, size_t err_len)
{
	const char *colon = strchr(text, ':');
	const char *v = colon ? colon + 1 : "";
	size_t n = colon ? (size_t)(colon - text) : strlen(text);
	double d;

	if (n == 4 && !strncmp(text, "jpeg", 4)) {
		if (parse_num(v, 1, 100, &d) || d != floor(d))
			goto bad_value;
		p->jpeg_quality = (int)d;
		return 0;
	}
	if (n == 7 && !strncmp(text, "defocus", 7)) {
		if (parse_num(v, 0, 50, &d))
			goto bad_value;
		p->defocus_px = d;
		return 0;
	}
	if (n == 5 && !strncmp(text, "noise", 5)) {
		if (parse_num(v, 1, 100, &d))
			goto bad_value;
		p->noise_factor = d;
		return 0;
	}
	if (n == 6 && !strncmp(text, "offset", 6)) {
		if (parse_num(v, 0, 100, &d))
			goto bad_value;
		p->offset_mm = d;
		return 0;
	}
	if (n == 4 && !strncmp(text, "cast", 4)) {
		char buf[128], *save = NULL, *tok;
		int k = 0;

		if (strlen(v) >= sizeof(buf))
			goto bad_value;
		strcpy(buf, v);
		for (tok = strtok_r(buf, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
			if (k == 3 || parse_num(tok, 0.01, 100, &p->cast[k]))
				goto bad_value;
			k++;
		}
		if (k != 3)
			goto bad_value;
		return 0;
	}
	snprintf(err, err_len, "--perturb '%s': not jpeg:Q, defocus:SIGMA_PX, noise:FACTOR, "
		 "cast:R,G,B or offset:MM", text);
	return -EINVAL;
bad_value:
	snprintf(err, err_len, "--perturb '%s': bad value (jpeg:1..100, defocus:0..50 px, "
		 "noise:1..100, cast:R,G,B each 0.01..100, offset:0..100 mm)", text);
	return -EINVAL;
}

/* Separable Gaussian blur of the colour channels in place; returns Σ k² of the 2D kernel
 * (the share of white noise variance it keeps), or −1 when out of memory. */
static double gaussian_blur(struct image *img, double sigma)
{
	int radius = (int)ceil(3 * sigma), w = img->width, h = img->height;
	int klen = 2 * radius + 1, n = w > h ? w : h;
	double *k = malloc(sizeof(double) * (size_t)klen), sum = 0, sum2 = 0;
	float *line = malloc(sizeof(float) * (size_t)n * 3);

	if (!k || !line) {
		free(k);
		free(line);
		return -1;
	}
	for (int i = 0; i < klen; i++) {
		double x = i - radius;

		k[i] = exp(-0.5 * x * x / (sigma * sigma));
		sum += k[i];
	}
	for (int i = 0; i < klen; i++) {
		k[i] /= sum;
		sum2 += k[i] * k[i];
	}
	for (int y = 0; y < h; y++) { /* rows */
		for (int x = 0; x < w; x++)
			for (int c = 0; c < 3; c++)
				line[3 * x + c] = image_at(img, x, y)[c];
		for (int x = 0; x < w; x++) {
			double acc[3] = { 0, 0, 0 };

			for (int i = 0; i < klen; i++) {
				int xx = x + i - radius;

				xx = xx < 0 ? 0 : xx >= w ? w - 1 : xx;
				for (int c = 0; c < 3; c++)
					acc[c] += k[i] * line[3 * xx + c];
			}
			for (int c = 0; c < 3; c++)
				image_at(img, x, y)[c] = (float)acc[c];
		}
	}
	for (int x = 0; x < w; x++) { /* columns */
		for (int y = 0; y < h; y++)
			for (int c = 0; c < 3; c++)
				line[3 * y + c] = image_at(img, x, y)[c];
		for (int y = 0; y < h; y++) {
			double acc[3] = { 0, 0, 0 };

			for (int i = 0; i < klen; i++) {
				int yy = y + i - radius;

				yy = yy < 0 ? 0 : yy >= h ? h - 1 : yy;
				for (int c = 0; c < 3; c++)
					acc[c] += k[i] * line[3 * yy + c];
			}
			for (int c = 0; c < 3; c++)
				image_at(img, x, y)[c] = (float)acc[c];
		}
	}
	free(k);
	free(line);
	return sum2 * sum2;
}

/* Add Gaussian noise of variance share × (noise_gain v + noise_floor) to every colour value. */
static void add_noise(struct image *img, double share, double noise_gain, double noise_floor,
		      struct rng *r)
{
	size_t n = (size_t)img->width * img->height;

	if (!(share > 0))
		return;
	for (size_t i = 0; i < n; i++) {
		float *p = img->pixels + i * (size_t)img->channels;

		for (int c = 0; c < 3; c++) {
			double v = p[c] > 0 ? p[c] : 0;
			double sd = sqrt(share * (noise_gain * v + noise_floor));

			p[c] = (float)(p[c] + sd * rng_gaussian(r));
		}
	}
}

int grader_perturb_apply(const struct grader *g, const struct grader_perturb *p,
			 struct image *const *frames, int frame_count, uint64_t seed,
			 uint64_t pearl_index)
{
	return grader_perturb_apply_jpeg(g, p, frames, frame_count, seed, pearl_index, NULL);
}

int grader_perturb_apply_jpeg(const struct grader *g, const struct grader_perturb *p,
			      struct image *const *frames, int frame_count, uint64_t seed,
			      uint64_t pearl_index, struct jpeg_error *jpeg)
{
	const struct rig_config *cfg = g->cfg;

	for (int i = 0; i < frame_count; i++) {
		struct image *img = frames[i];
		size_t n = (size_t)img->width * img->height;
		double exposure_us, gain, ng, nf;
		struct rng r;

		step_exposure(cfg, &cfg->steps[i < cfg->step_count ? i : 0], &exposure_us, &gain);
		grader_noise_model(&cfg->camera, gain, exposure_us, GRADER_SOURCE_SENSOR, &ng, &nf);
		rng_stream(&r, seed ^ PERTURB_SALT, pearl_index * PEARL_FIT_MAX_PATTERNS + (uint64_t)i);
		if (p->defocus_px > 0) {
			double kept = gaussian_blur(img, p->defocus_px);

			if (kept < 0)
				return -ENOMEM;
			/* the sensor noise came after the optics: put back what the blur smoothed */
			add_noise(img, 1 - kept, ng, nf, &r);
		}
		if (p->cast[0] != 1 || p->cast[1] != 1 || p->cast[2] != 1)
			for (size_t k = 0; k < n; k++) {
				float *px = img->pixels + k * (size_t)img->channels;

				for (int c = 0; c < 3; c++)
					px[c] = (float)fmin(px[c] * p->cast[c], 1.0);
			}
		if (p->noise_factor > 1)
			add_noise(img, p->noise_factor * p->noise_factor - 1, ng, nf, &r);
		if (p->defocus_px > 0 || p->noise_factor > 1)
			for (size_t k = 0; k < n; k++) {
				float *px = img->pixels + k * (size_t)img->channels;

				for (int c = 0; c < 3; c++)
					px[c] = px[c] < 0 ? 0.0f : px[c] > 1 ? 1.0f : px[c];
			}
		if (p->jpeg_quality > 0) {
			int ret = grader_jpeg_roundtrip_error(img, p->jpeg_quality,
							      jpeg ? &jpeg[i] : NULL);

			if (ret)
				return ret;
		}
	}
	return 0;
}

/* ---- JPEG ------------------------------------------------------------------------------------ */

int grader_jpeg_roundtrip(struct image *img, int quality)
{
	return grader_jpeg_roundtrip_error(img, quality, NULL);
}

int grader_jpeg_roundtrip_error(struct image *img, int quality, struct jpeg_error *jpeg)
{
	void *encoded = NULL;
	size_t len = 0;
	int ret;

	/* no caller has room for a message */
	ret = image_jpeg_roundtrip_keep(img, quality, jpeg ? &encoded : NULL, &len, NULL, 0);
	if (!ret && jpeg) {
		ret = jpeg_error_from_memory(encoded, len, jpeg, NULL, 0);
		if (ret == -EINVAL)
			ret = -EIO; /* our own encoder's output: the codec failed */
	}
	free(encoded);
	return ret;
}
