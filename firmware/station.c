/* The inspection station (station.h). One pearl at a time: the simulated and real feeders
 * both eject "the pearl in the seat", so the next pearl cannot be fed before this one's bin is
 * known; capture of pearl N+1 therefore never overlaps analysis of pearl N here (the sim
 * camera's renderer already runs on both cores, see docs/architecture.md). */
#include "station.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>

#include "cli.h"
#include "grader.h"
#include "signals.h"
#include "store.h"
#include "vision.h"

static double now_ms(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return ts.tv_sec * 1e3 + ts.tv_nsec / 1e6;
}

void rig_sleep_ms(int ms)
{
	struct timespec ts = { .tv_sec = ms / 1000, .tv_nsec = (long)(ms % 1000) * 1000000L };

	while (nanosleep(&ts, &ts) && errno == EINTR && !signals_stop_requested)
		;
}

static const char *const stage_names[STATION_STAGES] = {
	[STAGE_FEED] = "feed",
	[STAGE_CAPTURE] = "capture",
	[STAGE_MEASURE] = "measure",
	[STAGE_STORE] = "store",
	[STAGE_EJECT] = "eject",
};

const char *station_stage_name(enum station_stage stage)
{
	return (unsigned)stage < STATION_STAGES ? stage_names[stage] : "?";
}

/* ---- the rig's devices -------------------------------------------------------------------- */

static bool is_sim(const char *driver)
{
	return !strcmp(driver, "sim");
}

/* mm per pixel of the pinhole at the seat: the pixel pitch times distance over focal length. */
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

static int load_calibration(struct rig *rig, char *err, size_t err_len)
{
	const struct rig_config *cfg = rig->cfg;
	char what[512];
	int ret;

	rig->mm_per_px = cfg->mm_per_px;
	rig->scale_source = cfg->mm_per_px > 0 ? (cfg->calibration_loaded ? "calibration" :
						   "config") : "none";
	if (!(rig->mm_per_px > 0) && is_sim(cfg->camera.driver)) {
		/* the simulator's geometry is exact: a nominal scale until calibrated */
		rig->mm_per_px = nominal_mm_per_px(cfg, rig->camera.width);
		rig->scale_source = "geometry (nominal)";
	}
	if (!cfg->flat_field_path[0])
		return 0;
	ret = image_read_pfm(&rig->flat_field, cfg->flat_field_path, what, sizeof(what));
	if (ret) {
		snprintf(err, err_len, "%s: flat field: %s (run pearlrig calibrate --white)",
			 cfg->calibration_loaded ? cfg->calibration_path : cfg->path, what);
		return -EINVAL;
	}
	if (rig->flat_field.width != rig->camera.width ||
	    rig->flat_field.height != rig->camera.height) {
		snprintf(err, err_len, "%s: flat field %s is %d x %d but the camera gives %d x %d "
			 "(run pearlrig calibrate --white again)",
			 cfg->calibration_loaded ? cfg->calibration_path : cfg->path,
			 cfg->flat_field_path, rig->flat_field.width, rig->flat_field.height,
			 rig->camera.width, rig->camera.height);
		image_free(&rig->flat_field);
		return -EINVAL;
	}
	return 0;
}

int rig_open(struct rig *rig, const struct rig_config *cfg, unsigned parts,
	     const char *cache_dir, char *err, size_t err_len)
{
	int ret;

	memset(rig, 0, sizeof(*rig));
	rig->cfg = cfg;
	rig->scale_source = "none";
	if (rig_config_uses_sim(cfg)) {
		ret = sim_world_create(&rig->world, &cfg->geometry, &cfg->population, cache_dir);
		if (ret) {
			snprintf(err, err_len, "%s: the simulated rig refused its [geometry] or "
				 "[feeder]: %s", cfg->path, strerror(-ret));
			return ret == -ENOMEM ? -ENOMEM : -EINVAL;
		}
	}
	if (parts & RIG_LIGHTS) {
		ret = hal_lights_open(&rig->lights, &cfg->lights, rig->world);
		if (ret) {
			snprintf(err, err_len, "lights (driver %s, chip %s): %s", cfg->lights.driver,
				 cfg->lights.chip, rig->lights.error);
			goto out_close;
		}
		rig->open |= RIG_LIGHTS;
		ret = rig_set_pattern(rig, -1, err, err_len);
		if (ret)
			goto out_close;
	}
	if (parts & RIG_CAMERA) {
		ret = hal_camera_open(&rig->camera, &cfg->camera, rig->world);
		if (ret) {
			snprintf(err, err_len, "camera (driver %s, device %s): %s", cfg->camera.driver,
				 cfg->camera.device, rig->camera.error);
			goto out_close;
		}
		rig->open |= RIG_CAMERA;
		ret = load_calibration(rig, err, err_len);
		if (ret)
			goto out_close;
		ret = rig->camera.ops->start(&rig->camera);
		if (ret) {
			snprintf(err, err_len, "camera (driver %s, device %s): cannot start: %s",
				 cfg->camera.driver, cfg->camera.device, rig->camera.error);
			goto out_close;
		}
		rig->streaming = true;
	}
	if (parts & RIG_FEEDER) {
		ret = hal_feeder_open(&rig->feeder, &cfg->feeder, rig->world);
		if (ret) {
			snprintf(err, err_len, "feeder (driver %s, chip %s): %s", cfg->feeder.driver,
				 cfg->feeder.chip, rig->feeder.error);
			goto out_close;
		}
		rig->open |= RIG_FEEDER;
	}
	return 0;
out_close:
	rig_close(rig);
	return ret;
}

void rig_close(struct rig *rig)
{
	if (rig->open & RIG_LIGHTS) {
		double off[HAL_MAX_CHANNELS] = { 0 };

		rig->lights.ops->set(&rig->lights, off); /* close switches off too */
	}
	if (rig->streaming) {
		rig->camera.ops->stop(&rig->camera);
		rig->streaming = false;
	}
	if (rig->open & RIG_CAMERA)
		rig->camera.ops->close(&rig->camera);
	if (rig->open & RIG_LIGHTS)
		rig->lights.ops->close(&rig->lights);
	if (rig->open & RIG_FEEDER)
		rig->feeder.ops->close(&rig->feeder);
	rig->open = 0;
	image_free(&rig->flat_field);
	if (rig->world)
		sim_world_destroy(rig->world);
	rig->world = NULL;
}

int rig_set_pattern(struct rig *rig, int pattern, char *err, size_t err_len)
{
	double power[HAL_MAX_CHANNELS] = { 0 };
	int ret;

	if (pattern >= 0)
		memcpy(power, rig->cfg->patterns[pattern].power, sizeof(power));
	ret = rig->lights.ops->set(&rig->lights, power);
	if (ret)
		snprintf(err, err_len, "lights: cannot set %s: %s",
			 pattern >= 0 ? rig->cfg->patterns[pattern].name : "off", rig->lights.error);
	return ret;
}

int rig_capture(struct rig *rig, const struct rig_step *step, struct camera_frame *frame,
		int *attempts, char *err, size_t err_len)
{
	const struct rig_config *cfg = rig->cfg;
	const char *name = cfg->patterns[step->pattern].name;
	struct camera *cam = &rig->camera;
	int ret, last = 0;

	ret = rig_set_pattern(rig, step->pattern, err, err_len);
	if (ret)
		return ret;
	if (cfg->settle_ms > 0)
		rig_sleep_ms(cfg->settle_ms);
	ret = cam->ops->set_exposure(cam, step->exposure_us, step->gain);
	if (ret) {
		snprintf(err, err_len, "camera: cannot set exposure %g us, gain %g: %s",
			 step->exposure_us, step->gain, cam->error);
		return ret;
	}
	for (int tries = 0; tries <= cfg->retries;) {
		if (signals_stop_requested)
			return -EINTR;
		(*attempts)++;
		ret = cam->ops->grab(cam, frame, cfg->grab_timeout_ms);
		if (ret == 0)
			return 0;
		if (ret == -EINTR)
			continue; /* a signal: the flag decides */
		if (ret == -ENODEV) {
			snprintf(err, err_len, "camera vanished: %s", cam->error);
			return ret;
		}
		if (ret != -ETIMEDOUT && ret != -EIO && ret != -EAGAIN) {
			snprintf(err, err_len, "camera: %s", cam->error);
			return ret;
		}
		last = ret;
		tries++;
	}
	snprintf(err, err_len, "pattern %s: %s after %d attempts (%s)", name,
		 last == -ETIMEDOUT ? "grab timed out" : "no usable frame", cfg->retries + 1,
		 cam->error);
	return last;
}

/* A white sphere of diameter_mm on the seat of the simulated rig. */
static int place_sim_ball(struct rig *rig, double diameter_mm, char *err, size_t err_len)
{
	struct sim_pearl_truth t;
	struct render_pearl *p = &t.pearl;

	sim_population_draw(sim_world_population(rig->world), 1, 0, &t);
	p->diameter_mm = diameter_mm;
	p->shape = RENDER_SHAPE_SPHERE;
	p->axis_ratio = 1;
	p->taper = 0;
	p->relief_amplitude = 0;
	p->blemish_density_per_mm2 = 0;
	memset(p->position_mm, 0, sizeof(p->position_mm));
	memset(p->orientation, 0, sizeof(p->orientation));
	for (int i = 0; i < 3; i++) {
		p->orientation[i][i] = 1;
		p->body_rgb[i] = 0.9;
	}
	t.family = SIM_BODY_WHITE;
	return sim_world_place(rig->world, &t, err, err_len);
}

int rig_calibrate_scale(struct rig *rig, double ball_mm, const struct image *flat,
			double *mm_per_px, bool *hardware, char *err, size_t err_len)
{
	const struct rig_config *cfg = rig->cfg;
	struct camera_frame frame = { 0 };
	struct vision_params params;
	char why[512];
	int ret, attempts = 0;

	*hardware = false;
	*mm_per_px = 0;
	if (cfg->step_count < 1) {
		snprintf(err, err_len, "%s: [plan] has no steps to image the ball with", cfg->path);
		return -EINVAL;
	}
	if (rig->world && is_sim(cfg->feeder.driver)) {
		ret = place_sim_ball(rig, ball_mm, err, err_len);
		if (ret)
			return ret;
	}
	ret = rig_capture(rig, &cfg->steps[cfg->measure_step], &frame, &attempts, err,
			  err_len);
	if (ret) {
		*hardware = ret != -EINTR;
		goto out_free;
	}
	if (flat && flat->pixels)
		vision_apply_flat_field(&frame.rgb, flat);
	vision_params_default(&params);
	ret = station_outline_params(cfg, &frame.rgb, &params, why, sizeof(why));
	if (ret) {
		snprintf(err, err_len, "reference ball: %s", why);
		goto out_free;
	}
	ret = vision_calibrate_scale(&frame.rgb, ball_mm, &params, mm_per_px);
	if (ret == -ENOENT)
		snprintf(err, err_len, "reference ball: not exactly one ball whole in the %s frame "
			 "(is it on the seat?)",
			 cfg->patterns[cfg->steps[cfg->measure_step].pattern].name);
	else if (ret)
		snprintf(err, err_len, "reference ball: %s", strerror(-ret));
out_free:
	image_free(&frame.rgb);
	return ret;
}

int station_load_config(const char *command, const char *path, struct rig_config **out)
{
	struct rig_config *cfg = malloc(sizeof(*cfg));
	char err[2048];
	int ret;

	*out = NULL;
	if (!cfg) {
		cli_error(command, "out of memory");
		return PEARLRIG_EXIT_INTERNAL;
	}
	ret = rig_config_load(path, cfg, err, sizeof(err));
	if (ret) {
		cli_error(command, "--rig %s", err);
		free(cfg);
		return ret == -ENOMEM ? PEARLRIG_EXIT_INTERNAL : PEARLRIG_EXIT_BAD_INPUT;
	}
	*out = cfg;
	return 0;
}

int station_open_exit(int ret)
{
	return ret == -EINVAL ? PEARLRIG_EXIT_BAD_INPUT :
	       ret == -ENOMEM ? PEARLRIG_EXIT_INTERNAL : PEARLRIG_EXIT_HARDWARE;
}

/* ---- output helpers ------------------------------------------------------------------------ */

/* Append a JSON string to buf (frame paths). */
static void json_append(char *buf, size_t len, const char *s)
{
	size_t n = strlen(buf);

	for (; *s && n + 8 < len; s++) {
		if (*s == '"' || *s == '\\')
			buf[n++] = '\\';
		buf[n++] = *s;
	}
	buf[n] = '\0';
}

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;

	return (x > y) - (x < y);
}

static double median(double *v, int n)
{
	if (n <= 0)
		return 0;
	qsort(v, (size_t)n, sizeof(*v), cmp_double);
	return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/* ---- one pearl ------------------------------------------------------------------------------ */

struct pearl_result {
	struct store_pearl row;
	struct pearl_measurement m;
	char reason[512];
	char frames_json[8192];
	double truth_diameter_mm;
	double stage_ms[STATION_STAGES];
	int attempts;
	struct grader_result grade;
	char grade_json[GRADER_JSON_MAX];
};

struct station {
	const struct rig_config *cfg;
	const struct station_options *opt;
	struct rig rig;
	struct grader *grader;            /* NULL when grading is off */
	struct store *store;
	int64_t run_id;
	char frames_dir[RIG_PATH_LEN];
	struct camera_frame frames[RIG_MAX_STEPS];
	struct vision_params vision;
	double *stage_ms[STATION_STAGES];
	int stage_count, stage_cap;
};

static int save_frames(struct station *st, struct pearl_result *r, int captured)
{
	size_t n;

	strcpy(r->frames_json, "[");
	for (int i = 0; i < captured; i++) {
		char path[RIG_PATH_LEN + 128], what[512];
		const struct rig_step *step = &st->cfg->steps[i];
		int ret;

		snprintf(path, sizeof(path), "%s/run%lld-pearl%04d-%d-%s.png", st->frames_dir,
			 (long long)st->run_id, r->row.seq, i, st->cfg->patterns[step->pattern].name);
		ret = image_write_8bit(&st->frames[i].rgb, path, what, sizeof(what));
		if (ret) {
			fprintf(st->opt->progress, "pearlrig inspect: cannot save frame: %s\n", what);
			continue;
		}
		n = strlen(r->frames_json);
		if (n + strlen(path) + 8 >= sizeof(r->frames_json))
			break;
		if (n > 1)
			strcat(r->frames_json, ",");
		strcat(r->frames_json, "\"");
		json_append(r->frames_json, sizeof(r->frames_json) - 2, path);
		strcat(r->frames_json, "\"");
	}
	strcat(r->frames_json, "]");
	return 0;
}

/* The median luminance of a frame's outermost two rows and columns (the enclosure, or the
 * backlight; the pearl never fills the frame); -1 without colour or memory. */
static double border_median(const struct image *img)
{
	int w = img->width, h = img->height, n = 0;
	double *v = malloc(sizeof(double) * (size_t)(4 * (w + h)));
	double bg;

	if (!v || img->channels < 3) {
		free(v);
		return -1;
	}
	for (int y = 0; y < h; y++) {
		for (int x = 0; x < w; x++) {
			const float *p;

			if (x >= 2 && x < w - 2 && y >= 2 && y < h - 2) {
				x = w - 3; /* jump to the right border */
				continue;
			}
			p = image_at(img, x, y);
			v[n++] = 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2];
		}
	}
	bg = median(v, n);
	free(v);
	return bg;
}

/* The background of a frame: the border's median. Pixels brighter than 1.5 times that (and
 * at least 0.02 above it) are pearl: a fixed level cannot serve both a long exposure,
 * where the enclosure itself reaches 0.05 of full scale, and a dark pearl. */
double station_background_level(const struct image *img, double floor_level)
{
	double bg = border_median(img), level;

	if (bg < 0)
		return floor_level;
	level = bg + (bg > 0.04 ? 0.5 * bg : 0.02);
	return level > floor_level ? (level < 0.5 ? level : 0.5) : floor_level;
}

/* Behind a silhouette the border is the backlight: pixels darker than half of it are pearl
 * (the soft mask then measures the edge against the backlight around it). */
double station_silhouette_level(const struct image *img, double *backlight)
{
	double bg = border_median(img);

	if (bg < 0)
		bg = 0;
	if (backlight)
		*backlight = bg;
	return 0.5 * bg;
}

int station_outline_params(const struct rig_config *cfg, const struct image *frame,
			   struct vision_params *params, char *why, size_t why_len)
{
	const struct rig_step *step = &cfg->steps[cfg->measure_step];
	double backlight;

	if (!rig_config_measures_silhouette(cfg)) {
		params->polarity = VISION_BRIGHT_ON_DARK;
		params->background_level = station_background_level(frame,
								    params->background_level);
		return 0;
	}
	params->polarity = VISION_DARK_ON_BRIGHT;
	params->background_level = station_silhouette_level(frame, &backlight);
	if (backlight < STATION_BACKLIGHT_MIN) {
		snprintf(why, why_len, "the %s frame's background is at %.3f of full scale, not "
			 "backlit (is the backlight on channel %d working? at least %.2f is needed)",
			 cfg->patterns[step->pattern].name, backlight, cfg->backlight_channel,
			 STATION_BACKLIGHT_MIN);
		return -ENOENT;
	}
	return 0;
}

int station_measure(const struct rig_config *cfg, const struct image *flat_field,
		    const struct vision_params *base, struct camera_frame *frames,
		    struct pearl_measurement *m, char *why, size_t why_len)
{
	const struct image *outline = &frames[cfg->measure_step].rgb;
	const struct image *colour = &frames[cfg->colour_step].rgb;
	struct vision_params params = *base;
	int ret;

	memset(m, 0, sizeof(*m));
	if (flat_field && flat_field->pixels)
		for (int i = 0; i < cfg->step_count; i++)
			vision_apply_flat_field(&frames[i].rgb, flat_field);
	ret = station_outline_params(cfg, outline, &params, why, why_len);
	if (ret)
		return ret;
	ret = vision_measure_pair(outline, colour, &params, m);
	if (ret) {
		snprintf(why, why_len, "vision: %s", strerror(-ret));
		return ret;
	}
	if (m->pearl_count != 1) {
		snprintf(why, why_len, "%d pearl-sized blobs in the %s frame (want 1)",
			 m->pearl_count, cfg->patterns[cfg->steps[cfg->measure_step].pattern].name);
		return -ENOENT;
	}
	if (m->touches_edge) {
		snprintf(why, why_len, "the pearl is cut by the frame's edge");
		return -ENOENT;
	}
	return 0;
}

static void measure(struct station *st, struct pearl_result *r)
{
	if (station_measure(st->cfg, &st->rig.flat_field, &st->vision, st->frames, &r->m,
			    r->reason, sizeof(r->reason))) {
		r->row.status = STORE_UNGRADABLE;
	} else {
		struct store_pearl *p = &r->row;

		p->measured = true;
		p->diameter_mm = r->m.diameter_mm;
		p->major_mm = r->m.major_mm;
		p->minor_mm = r->m.minor_mm;
		p->roundness = r->m.roundness;
		p->shape = vision_shape_name(r->m.shape);
		memcpy(p->lab, r->m.mean_lab, sizeof(p->lab));
		p->highlight_fraction = r->m.highlight_fraction;
		p->sharpness = r->m.sharpness;
	}
}

static void report(struct station *st, const struct pearl_result *r)
{
	const struct store_pearl *p = &r->row;
	FILE *f = st->opt->out;

	fprintf(f, "{\"run\":%lld,\"seq\":%d,\"pearl_id\":%llu,\"status\":\"%s\",\"reason\":",
		(long long)st->run_id, p->seq, (unsigned long long)p->pearl_id,
		store_status_name(p->status));
	cli_json_string(f, p->reason);
	fprintf(f, ",\"bin\":%d", p->bin);
	if (p->measured) {
		fputs(",\"diameter_mm\":", f);
		cli_json_number(f, p->diameter_mm);
		fputs(",\"major_mm\":", f);
		cli_json_number(f, p->major_mm);
		fputs(",\"minor_mm\":", f);
		cli_json_number(f, p->minor_mm);
		fputs(",\"roundness\":", f);
		cli_json_number(f, p->roundness);
		fputs(",\"shape\":", f);
		cli_json_string(f, p->shape);
		fputs(",\"lab\":[", f);
		for (int c = 0; c < 3; c++) {
			if (c)
				fputc(',', f);
			cli_json_number(f, p->lab[c]);
		}
		fputs("],\"highlight_fraction\":", f);
		cli_json_number(f, p->highlight_fraction);
		fputs(",\"sharpness\":", f);
		cli_json_number(f, p->sharpness);
	}
	if (isfinite(r->truth_diameter_mm)) {
		fputs(",\"truth_diameter_mm\":", f);
		cli_json_number(f, r->truth_diameter_mm);
	}
	if (p->grading_json)
		fprintf(f, ",\"grading\":%s", p->grading_json);
	fprintf(f, ",\"frames\":%s}\n", r->frames_json);
	fflush(f);
}

static int keep_latencies(struct station *st, const struct pearl_result *r)
{
	if (st->stage_count == st->stage_cap) {
		int cap = st->stage_cap ? 2 * st->stage_cap : 64;

		for (int s = 0; s < STATION_STAGES; s++) {
			double *v = realloc(st->stage_ms[s], (size_t)cap * sizeof(double));

			if (!v)
				return -ENOMEM;
			st->stage_ms[s] = v;
		}
		st->stage_cap = cap;
	}
	for (int s = 0; s < STATION_STAGES; s++)
		st->stage_ms[s][st->stage_count] = r->stage_ms[s];
	st->stage_count++;
	return 0;
}

enum pearl_outcome { PEARL_NEXT, PEARL_END, PEARL_HARDWARE, PEARL_STORE_FAILED };

/* Inspect the pearl now in the seat (fed as pearl_id). */
static enum pearl_outcome inspect_one(struct station *st, int seq, uint64_t pearl_id,
				      struct pearl_result *r, struct station_summary *sum)
{
	const struct rig_config *cfg = st->cfg;
	struct rig *rig = &st->rig;
	enum pearl_outcome outcome = PEARL_NEXT;
	char err[512] = "", off_err[512];
	int captured = 0, ret = 0, bins;
	double t;

	r->row.seq = seq;
	r->row.pearl_id = pearl_id;
	r->row.status = STORE_DONE;
	r->row.bin = -1;
	r->truth_diameter_mm = NAN;
	strcpy(r->frames_json, "[]");

	t = now_ms();
	for (int i = 0; i < cfg->step_count; i++) {
		ret = rig_capture(rig, &cfg->steps[i], &st->frames[i], &r->attempts, err,
				  sizeof(err));
		if (ret)
			break;
		captured++;
	}
	/* lights off between pearls (and before anything else after a failure) */
	if (rig_set_pattern(rig, -1, off_err, sizeof(off_err))) {
		fprintf(st->opt->progress, "pearlrig inspect: %s\n", off_err);
		outcome = PEARL_HARDWARE;
	}
	if (ret == -EINTR) {
		r->row.status = STORE_ABANDONED;
		snprintf(r->reason, sizeof(r->reason), "stopped by %s during capture",
			 signals_stop_requested == SIGINT ? "SIGINT" : "SIGTERM");
	} else if (ret) {
		r->row.status = STORE_FAILED;
		snprintf(r->reason, sizeof(r->reason), "%s", err);
		if (ret == -ENODEV) {
			sum->camera_vanished = true;
			snprintf(sum->end_reason, sizeof(sum->end_reason), "%s", err);
			outcome = PEARL_HARDWARE;
		} else if (ret != -ETIMEDOUT && ret != -EIO && ret != -EAGAIN) {
			snprintf(sum->end_reason, sizeof(sum->end_reason), "%s", err);
			outcome = PEARL_HARDWARE;
		}
	}
	r->stage_ms[STAGE_CAPTURE] = now_ms() - t;

	t = now_ms();
	if (r->row.status == STORE_DONE)
		measure(st, r);
	if (st->frames_dir[0] && captured)
		save_frames(st, r, captured);
	r->row.reason = r->reason[0] ? r->reason : NULL;
	r->row.frames_json = r->frames_json;
	if (rig->world && is_sim(cfg->feeder.driver)) {
		struct sim_pearl_truth truth;

		if (!sim_world_truth(rig->world, pearl_id, &truth))
			r->truth_diameter_mm = truth.pearl.diameter_mm;
	}
	r->row.truth_diameter_mm = r->truth_diameter_mm;
	/* grade (analysis-by-synthesis, firmware/grader.h): an ungradable verdict makes the row
	 * ungradable with the grader's reason, so it goes to the reject bin */
	if (st->grader && r->row.measured &&
	    grader_station_grade(st->grader, st->frames, cfg->step_count, &r->m, &r->grade, &r->row,
				 r->grade_json, sizeof(r->grade_json)))
		fprintf(st->opt->progress, "pearlrig inspect: pearl %d: grading failed: %s\n", seq,
			r->grade.reason);
	bins = rig->feeder.bin_count > 0 ? rig->feeder.bin_count : 2;
	r->row.bin = r->row.status == STORE_DONE ? 0 : (bins > 1 ? 1 : 0);
	r->stage_ms[STAGE_MEASURE] = now_ms() - t;

	t = now_ms();
	ret = store_add_pearl(st->store, st->run_id, &r->row, NULL, err, sizeof(err));
	r->stage_ms[STAGE_STORE] = now_ms() - t;
	if (ret) {
		fprintf(st->opt->progress, "pearlrig inspect: %s\n", err);
		snprintf(sum->end_reason, sizeof(sum->end_reason), "%s", err);
		return PEARL_STORE_FAILED; /* not reported: it is not stored */
	}
	report(st, r);

	t = now_ms();
	ret = rig->feeder.ops->eject(&rig->feeder, r->row.bin);
	r->stage_ms[STAGE_EJECT] = now_ms() - t;
	if (ret) {
		snprintf(sum->end_reason, sizeof(sum->end_reason), "feeder: cannot eject to bin "
			 "%d: %s", r->row.bin, rig->feeder.error);
		outcome = PEARL_HARDWARE;
	}
	switch (r->row.status) {
	case STORE_DONE:
		sum->done++;
		break;
	case STORE_FAILED:
		sum->failed++;
		break;
	case STORE_UNGRADABLE:
		sum->ungradable++;
		break;
	case STORE_ABANDONED:
		sum->abandoned++;
		outcome = outcome == PEARL_NEXT ? PEARL_END : outcome;
		break;
	}
	return outcome;
}

static void progress_line(struct station *st, const struct pearl_result *r)
{
	FILE *f = st->opt->progress;
	const struct store_pearl *p = &r->row;

	if (st->opt->count > 0)
		fprintf(f, "pearl %d/%d: %s", p->seq, st->opt->count, store_status_name(p->status));
	else
		fprintf(f, "pearl %d: %s", p->seq, store_status_name(p->status));
	if (p->measured)
		fprintf(f, " %.2f mm %s", p->diameter_mm, p->shape);
	if (p->reason)
		fprintf(f, " (%s)", p->reason);
	fprintf(f, " [feed %.1f, capture %.1f, measure %.1f, store %.1f ms]\n",
		r->stage_ms[STAGE_FEED], r->stage_ms[STAGE_CAPTURE], r->stage_ms[STAGE_MEASURE],
		r->stage_ms[STAGE_STORE]);
	fflush(f);
}

/* Warn when the calibrated scale was measured in another frame than the outline is now (a
 * front-lit ball reads a few per cent off a silhouette): the calibration file's outline, or
 * for a file that does not record it, the first step's (where calibrate used to image the
 * ball). */
static void check_calibration_outline(const struct station *st)
{
	const struct rig_config *cfg = st->cfg;
	const char *now = cfg->patterns[cfg->steps[cfg->measure_step].pattern].name;
	const char *then = cfg->calibration_outline[0] ? cfg->calibration_outline :
			   cfg->patterns[cfg->steps[0].pattern].name;

	if (!cfg->calibration_loaded || !(cfg->mm_per_px > 0) || !strcmp(then, now))
		return;
	fprintf(st->opt->progress, "pearlrig inspect: warning: %s: the scale was calibrated in "
		"the %s frame%s, but the outline is measured in the %s frame: run pearlrig "
		"calibrate --rig %s --ball-mm D again\n", cfg->calibration_path, then,
		cfg->calibration_outline[0] ? "" : " (the file does not say; calibrate used the "
		"first step)", now, cfg->path);
}

static int prepare_frames_dir(struct station *st, char *err, size_t err_len)
{
	const char *dir = st->opt->frames_dir ? st->opt->frames_dir : st->cfg->frames_dir;

	if (!dir || !dir[0])
		return 0;
	if (strlen(dir) >= sizeof(st->frames_dir)) {
		snprintf(err, err_len, "frames directory: path too long");
		return -EINVAL;
	}
	strcpy(st->frames_dir, dir);
	if (mkdir(dir, 0777) && errno != EEXIST) {
		snprintf(err, err_len, "frames directory %s: %s", dir, strerror(errno));
		return -errno;
	}
	return 0;
}

int station_run(const struct rig_config *cfg, const struct station_options *opt,
		struct station_summary *sum)
{
	struct station *st = calloc(1, sizeof(*st));
	struct pearl_result *r = calloc(1, sizeof(*r));
	const char *db = opt->db_path && opt->db_path[0] ? opt->db_path :
			 cfg->db_path[0] ? cfg->db_path : "pearlrig.db";
	char err[1024], plan[RIG_MAX_STEPS * (RIG_NAME_LEN + 32)] = "";
	int exit_code = PEARLRIG_EXIT_OK, ret;
	double t_start;

	memset(sum, 0, sizeof(*sum));
	if (!st || !r) {
		fprintf(opt->progress, "pearlrig inspect: out of memory\n");
		free(st);
		free(r);
		return PEARLRIG_EXIT_INTERNAL;
	}
	st->cfg = cfg;
	st->opt = opt;
	if (cfg->step_count == 0) {
		fprintf(opt->progress, "pearlrig inspect: %s: [plan] has no steps (steps = "
			"NAME:EXPOSURE_US, ...)\n", cfg->path);
		exit_code = PEARLRIG_EXIT_BAD_INPUT;
		goto out_free;
	}
	for (int i = 0; i < cfg->step_count; i++) {
		size_t n = strlen(plan);

		snprintf(plan + n, sizeof(plan) - n, "%s%s:%g:%g", i ? "," : "",
			 cfg->patterns[cfg->steps[i].pattern].name, cfg->steps[i].exposure_us,
			 cfg->steps[i].gain);
	}
	if (prepare_frames_dir(st, err, sizeof(err))) {
		fprintf(opt->progress, "pearlrig inspect: --save-frames: %s\n", err);
		exit_code = PEARLRIG_EXIT_BAD_INPUT;
		goto out_free;
	}
	ret = store_open(&st->store, db, err, sizeof(err));
	if (ret) {
		fprintf(opt->progress, "pearlrig inspect: database %s\n", err);
		exit_code = PEARLRIG_EXIT_BAD_INPUT;
		goto out_free;
	}
	ret = rig_open(&st->rig, cfg, RIG_ALL, opt->cache_dir, err, sizeof(err));
	if (ret) {
		fprintf(opt->progress, "pearlrig inspect: %s\n", err);
		exit_code = station_open_exit(ret);
		goto out_close_store;
	}
	vision_params_default(&st->vision);
	st->vision.mm_per_px = st->rig.mm_per_px;
	if (!(st->rig.mm_per_px > 0))
		fprintf(opt->progress, "pearlrig inspect: %s: not calibrated, diameters will be 0 "
			"(run pearlrig calibrate --rig %s --ball-mm D)\n", cfg->path, cfg->path);
	check_calibration_outline(st);
	if (opt->grade) {
		ret = grader_open(&st->grader, cfg, opt->cache_dir, err, sizeof(err));
		if (ret) {
			fprintf(opt->progress, "pearlrig inspect: grading: %s\n", err);
			exit_code = ret == -EINVAL ? PEARLRIG_EXIT_BAD_INPUT : PEARLRIG_EXIT_INTERNAL;
			goto out_close_rig;
		}
	}
	fprintf(opt->progress, "pearlrig inspect: %s: %d x %d, %d steps (outline from %s%s, "
		"colour from %s), %.5f mm/px (%s)%s, db %s\n", cfg->path, st->rig.camera.width,
		st->rig.camera.height, cfg->step_count,
		cfg->patterns[cfg->steps[cfg->measure_step].pattern].name,
		rig_config_measures_silhouette(cfg) ? ", backlit" : "",
		cfg->patterns[cfg->steps[cfg->colour_step].pattern].name, st->rig.mm_per_px,
		st->rig.scale_source, st->rig.flat_field.pixels ? ", flat field" : "", db);
	ret = store_begin_run(st->store, cfg->path, plan, opt->version, &st->run_id, err,
			      sizeof(err));
	if (ret) {
		fprintf(opt->progress, "pearlrig inspect: %s\n", err);
		exit_code = PEARLRIG_EXIT_FAILED;
		goto out_close_rig;
	}
	sum->run_id = st->run_id;

	t_start = now_ms();
	for (int seq = 1; opt->count <= 0 || seq <= opt->count; seq++) {
		enum pearl_outcome outcome;
		uint64_t pearl_id = 0;
		double t;

		if (signals_stop_requested)
			break;
		memset(r, 0, sizeof(*r));
		t = now_ms();
		ret = st->rig.feeder.ops->next(&st->rig.feeder, &pearl_id, cfg->feeder_timeout_ms);
		r->stage_ms[STAGE_FEED] = now_ms() - t;
		if (ret == -EINTR && signals_stop_requested)
			break;
		if (ret == -ENODATA || ret == -ETIMEDOUT) {
			snprintf(sum->end_reason, sizeof(sum->end_reason), "%s",
				 ret == -ENODATA ? "the feeder is empty" : "no pearl arrived");
			break;
		}
		if (ret) {
			snprintf(sum->end_reason, sizeof(sum->end_reason), "feeder: %s",
				 st->rig.feeder.error);
			exit_code = PEARLRIG_EXIT_HARDWARE;
			break;
		}
		outcome = inspect_one(st, seq, pearl_id, r, sum);
		if (outcome != PEARL_STORE_FAILED) {
			progress_line(st, r);
			if (keep_latencies(st, r)) {
				exit_code = PEARLRIG_EXIT_INTERNAL;
				break;
			}
		}
		if (outcome == PEARL_HARDWARE) {
			exit_code = PEARLRIG_EXIT_HARDWARE;
			break;
		}
		if (outcome == PEARL_STORE_FAILED) {
			exit_code = PEARLRIG_EXIT_FAILED;
			break;
		}
		if (outcome == PEARL_END)
			break;
	}
	sum->seconds = (now_ms() - t_start) / 1e3;
	sum->stopped = signals_stop_requested != 0;
	for (int s = 0; s < STATION_STAGES; s++) {
		for (int i = 0; i < st->stage_count; i++)
			if (st->stage_ms[s][i] > sum->stage_max_ms[s])
				sum->stage_max_ms[s] = st->stage_ms[s][i];
		sum->stage_median_ms[s] = median(st->stage_ms[s], st->stage_count);
	}
out_close_rig:
	rig_close(&st->rig); /* lights off, camera stopped, on every path */
	grader_close(st->grader);
	if (st->run_id) {
		char text[1024];

		snprintf(text, sizeof(text), "%d done, %d failed, %d ungradable, %d abandoned%s%s",
			 sum->done, sum->failed, sum->ungradable, sum->abandoned,
			 sum->end_reason[0] ? "; " : "", sum->end_reason);
		if (store_end_run(st->store, st->run_id, text, err, sizeof(err)))
			fprintf(opt->progress, "pearlrig inspect: %s\n", err);
	}
out_close_store:
	store_close(st->store);
out_free:
	for (int s = 0; s < STATION_STAGES; s++)
		free(st->stage_ms[s]);
	for (int i = 0; i < RIG_MAX_STEPS; i++)
		image_free(&st->frames[i].rgb);
	free(st);
	free(r);
	return exit_code;
}
