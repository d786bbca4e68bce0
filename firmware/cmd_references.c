/* pearlrig references: synthetic reference pearls on each side of every class bound that
 * decides a grade, rendered under the rig's plan, graded the way real pearls are, and a
 * manifest (references.ini) that `pearlrig grade --references` compares pearls with. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "cli.h"
#include "commands.h"
#include "grader.h"
#include "render_controls.h"
#include "station.h"

static const char references_usage[] =
	"Usage: pearlrig references --rig FILE --out DIR [--format text|json]\n"
	"\n"
	"Renders reference pearls at the grade table's boundaries: for every luster and surface\n"
	"class bound that decides a grade, one pearl just inside it and one just outside (0.15 in\n"
	"ln m for luster, 40 % of the neighbouring class's width at most; for surface the spot\n"
	"density seen nearest to 40 % of the class width inside and outside, spots being whole),\n"
	"the other factor well inside the best class. Each is a white round pearl of the\n"
	"population's largest diameter (the finest steps of spot density) with a mid-bank nacre,\n"
	"rendered noiselessly under every step of the rig's plan as the fitter models the rig, and\n"
	"written as DIR/<reference>/<pattern>.png (8-bit sRGB, what pearlrig grade reads). Each\n"
	"is then graded from those files exactly as pearlrig grade grades a folder, and\n"
	"DIR/references.ini records every reference: its intended grade (the table's grade of\n"
	"the parameters as rendered), the parameters as rendered, and as fitted with their\n"
	"standard errors. One line per reference goes to stdout (--format json: one JSON array).\n"
	"\n"
	"  --rig FILE    the rig configuration (its [grading] table is the grade table)\n"
	"  --out DIR     where to write (created; existing references are replaced)\n"
	"  --format F    text (default) or json\n"
	"Exit: 0 written, 1 no reference could be graded, 2 bad options/config, 4 internal.\n";

#define REF_LUSTER_STEP_LN 0.15  /* ln m either side of a luster bound */
#define REF_CLASS_SHARE 0.4      /* at most this share of a neighbouring class's width */
#define REF_BEST_LUSTER_LN 0.3   /* the other factor: ln m this far inside the best bound */
#define REF_SEEDS 200            /* spot seeds tried for a surface reference */
#define REF_ARAGONITE_NM 360     /* the bank entry nearest this */
#define REF_DEPTH 0.5
#define REF_GRAIN 0.0

static const double ref_body_rgb[3] = { 0.90, 0.89, 0.87 }; /* the sim's white family */

struct ref {
	char name[GRADER_NAME_LEN];
	const char *factor;        /* "luster" or "surface" */
	int bound_class;           /* the class whose upper bound this is */
	double bound;
	bool inside;
	double target;             /* m or visible density aimed at */
	struct render_pearl pearl;
	struct render_blur blur;
	double visible_density;
	struct grade_inputs inputs;
	struct grade_result intended;
	int written;               /* frames written */
	struct grader_result result;
};

/* A file-name-safe copy of a class name. */
static void safe_name(const char *in, char *out, size_t len)
{
	size_t n = 0;

	for (; *in && n + 1 < len; in++)
		out[n++] = ((*in >= 'a' && *in <= 'z') || (*in >= 'A' && *in <= 'Z') ||
			    (*in >= '0' && *in <= '9') || *in == '-' || *in == '.') ? *in : '_';
	out[n] = '\0';
}

/* The reference pearl's base: white, round, seated, the sim's controls for luster l. */
static void base_pearl(const struct grader *g, double roughness_m, struct render_pearl *pearl,
		       struct render_blur *blur)
{
	const struct rig_config *cfg = g->cfg;
	struct render_scene scene;
	struct render_controls controls;
	int best = 0;

	render_scene_default(&scene);
	/* the luster control that gives this m (render_controls.h), so the blur is the sim's */
	controls.luster = log(roughness_m / 0.35) / log(0.05 / 0.35);
	controls.luster = controls.luster < 0 ? 0 : controls.luster > 1 ? 1 : controls.luster;
	controls.depth = REF_DEPTH;
	controls.grain = REF_GRAIN;
	render_controls_apply(&controls, &scene);
	*pearl = scene.pearl;
	*blur = scene.blur;
	pearl->diameter_mm = cfg->population.diameter_mm_max > 0 ? cfg->population.diameter_mm_max :
								    8.0;
	memcpy(pearl->body_rgb, ref_body_rgb, sizeof(ref_body_rgb));
	pearl->roughness_m = roughness_m;
	for (int k = 1; k < g->bank.count; k++)
		if (fabs(g->bank.aragonite_nm[k] - REF_ARAGONITE_NM) <
		    fabs(g->bank.aragonite_nm[best] - REF_ARAGONITE_NM))
			best = k;
	pearl->tables = g->bank.tables[best];
	pearl->blemish_density_per_mm2 = 0;
	pearl->seed = 1;
	memset(pearl->position_mm, 0, sizeof(pearl->position_mm));
	memset(pearl->orientation, 0, sizeof(pearl->orientation));
	for (int k = 0; k < 3; k++)
		pearl->orientation[k][k] = 1;
}

/* Width limit either side of a bound: REF_CLASS_SHARE of each finite neighbouring class. */
static double luster_step(const struct grade_table *t, int cls)
{
	double step = REF_LUSTER_STEP_LN;

	if (cls > 0)
		step = fmin(step, REF_CLASS_SHARE * log(t->luster[cls].bound / t->luster[cls - 1].bound));
	if (cls + 1 < t->luster_count && isfinite(t->luster[cls + 1].bound))
		step = fmin(step, REF_CLASS_SHARE * log(t->luster[cls + 1].bound /
							t->luster[cls].bound));
	return step;
}

static double surface_step(const struct grade_table *t, int cls)
{
	double lower = cls > 0 ? t->surface[cls - 1].bound : 0;
	double step = REF_CLASS_SHARE * (t->surface[cls].bound - lower);

	if (cls + 1 < t->surface_count && isfinite(t->surface[cls + 1].bound))
		step = fmin(step, REF_CLASS_SHARE * (t->surface[cls + 1].bound -
						     t->surface[cls].bound));
	return step;
}

/* Spots: the seed whose visible density lies on the wanted side of the bound and nearest the
 * target (spots come whole, so the density seen moves in steps of 1 / the zone's area). */
static int place_spots(const struct grader *g, struct ref *r)
{
	double best = INFINITY;
	uint64_t best_seed = 0;
	struct render_pearl p = r->pearl;
	int ret;

	p.blemish_density_per_mm2 = r->target;
	for (uint64_t seed = 1; seed <= REF_SEEDS; seed++) {
		double d;

		p.seed = seed;
		ret = pearl_fit_visible_blemish_density(&g->rig, &p, &d);
		if (ret)
			return ret;
		if ((r->inside ? d <= r->bound : d > r->bound) && fabs(d - r->target) < best) {
			best = fabs(d - r->target);
			best_seed = seed;
		}
	}
	if (!best_seed)
		return -ENOENT;
	r->pearl.blemish_density_per_mm2 = r->target;
	r->pearl.seed = best_seed;
	return 0;
}

static int add_refs(const struct grader *g, struct ref *refs, int *count)
{
	const struct grade_table *t = &g->table;
	bool luster_used[GRADE_MAX_CLASSES] = { false }, surface_used[GRADE_MAX_CLASSES] = { false };
	double best_m = t->luster[0].bound * exp(-REF_BEST_LUSTER_LN);
	int n = 0;

	for (int k = 0; k < t->grade_count; k++) {
		int l = t->grade[k].luster_worst, s = t->grade[k].surface_worst;

		if (l >= 0 && l < t->luster_count && isfinite(t->luster[l].bound))
			luster_used[l] = true;
		if (s >= 0 && s < t->surface_count && isfinite(t->surface[s].bound))
			surface_used[s] = true;
	}
	if (!isfinite(best_m))
		best_m = 0.05;
	for (int l = 0; l < t->luster_count; l++) {
		if (!luster_used[l])
			continue;
		for (int side = 0; side < 2; side++) {
			struct ref *r = &refs[n++];
			char cls[GRADER_NAME_LEN];
			double step = luster_step(t, l);

			safe_name(t->luster[l].name, cls, sizeof(cls));
			snprintf(r->name, sizeof(r->name), "luster-%.40s-%s", cls, side ? "out" : "in");
			r->factor = "luster";
			r->bound_class = l;
			r->bound = t->luster[l].bound;
			r->inside = !side;
			r->target = r->bound * exp(side ? step : -step);
			base_pearl(g, r->target, &r->pearl, &r->blur);
		}
	}
	for (int s = 0; s < t->surface_count; s++) {
		if (!surface_used[s])
			continue;
		for (int side = 0; side < 2; side++) {
			struct ref *r = &refs[n++];
			char cls[GRADER_NAME_LEN];
			double step = surface_step(t, s);
			int ret;

			safe_name(t->surface[s].name, cls, sizeof(cls));
			snprintf(r->name, sizeof(r->name), "surface-%.40s-%s", cls, side ? "out" : "in");
			r->factor = "surface";
			r->bound_class = s;
			r->bound = t->surface[s].bound;
			r->inside = !side;
			r->target = fmax(0, r->bound + (side ? step : -step));
			base_pearl(g, best_m, &r->pearl, &r->blur);
			ret = place_spots(g, r);
			if (ret == -ENOENT) {
				fprintf(stderr, "pearlrig references: %s: no spot pattern of the %.1f mm "
					"reference falls %s the %s bound %g /mm2; left out\n", r->name,
					r->pearl.diameter_mm, side ? "beyond" : "within",
					t->surface[s].name, r->bound);
				n--;
				continue;
			}
			if (ret)
				return ret;
		}
	}
	*count = n;
	return 0;
}

/* A silhouette step as camera_sim.c renders it, noiseless: the pearl (lit by the pattern's
 * LEDs, if any) covering the backlight by its coverage; frame units. */
static int render_silhouette(const struct grader *g, const struct ref *r, int step,
			     struct image *frame)
{
	const struct rig_config *cfg = g->cfg;
	const struct sim_geometry *geo = &cfg->geometry;
	const double *power = cfg->patterns[cfg->steps[step].pattern].power;
	double fpr = grader_step_frame_per_radiance(cfg, step), on = 0, all = 0, behind[3], bg[3];
	double backlight = sim_geometry_backlight_drive(geo, power);
	struct render_scene scene;
	struct render_context *ctx;
	struct render_output out;
	int w = g->rig.camera.width, h = g->rig.camera.height, ret;

	render_scene_default(&scene);
	scene.pearl = r->pearl;
	scene.blur = r->blur;
	scene.camera = g->rig.camera;
	scene.light_count = 0;
	for (int c = 0; c < geo->led_count; c++) {
		const double *p = geo->leds[c].position_mm;
		double e;

		if (!sim_geometry_is_led(geo, c) || !(geo->leds[c].power > 0))
			continue;
		e = geo->leds[c].power / fmax(1, p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
		all += e;
		on += e * power[c];
		if (power[c] > 0 && scene.light_count < RENDER_MAX_LIGHTS) {
			struct render_light *l = &scene.lights[scene.light_count++];

			memset(l, 0, sizeof(*l));
			l->kind = RENDER_LIGHT_DISC;
			memcpy(l->position_mm, p, sizeof(l->position_mm));
			l->radius_mm = geo->leds[c].radius_mm;
			l->power = geo->leds[c].power * power[c];
			l->spectrum = geo->leds[c].spectrum;
		}
	}
	for (int c = 0; c < 3; c++) {
		bg[c] = geo->enclosure_rgb[c] * (all > 0 ? on / all : 0);
		behind[c] = bg[c] + geo->backlight_rgb[c] * backlight;
	}
	scene.surroundings.kind = RENDER_SURROUNDINGS_UNIFORM;
	memcpy(scene.surroundings.top_rgb, bg, sizeof(bg));
	memcpy(scene.surroundings.bottom_rgb, bg, sizeof(bg));
	scene.mask = scene.light_count > 0 ? RENDER_MASK_ALL : RENDER_MASK_COMPOSITE;
	ret = render_prepare(&scene, &ctx);
	if (ret)
		return ret;
	ret = render_output_init_composite(&out, &scene);
	if (ret) {
		render_context_free(ctx);
		return ret;
	}
	ret = render_components(ctx, &out);
	render_context_free(ctx);
	if (!ret && (frame->width != w || frame->height != h || frame->channels != 3)) {
		image_free(frame);
		ret = image_init(frame, w, h, 3);
	}
	if (!ret)
		for (int y = 0; y < h; y++)
			for (int x = 0; x < w; x++) {
				const float *in = image_at(&out.composite, x, y);
				float *o = image_at(frame, x, y);

				for (int c = 0; c < 3; c++)
					o[c] = (float)(fpr * (in[c] * in[3] + behind[c] * (1 - in[3])));
			}
	render_output_free(&out);
	return ret;
}

/* Render every plan step of a reference into DIR/<name>/<pattern>.png. */
static int write_frames(const struct grader *g, const char *dir, struct ref *r, char *err,
			size_t err_len)
{
	const struct rig_config *cfg = g->cfg;
	char sub[RIG_PATH_LEN + 128], path[RIG_PATH_LEN + 256];
	struct image frame = { 0 };
	int ret = 0;

	snprintf(sub, sizeof(sub), "%s/%s", dir, r->name);
	if (mkdir(sub, 0777) && errno != EEXIST) {
		ret = -errno;
		snprintf(err, err_len, "%s: %s", sub, strerror(errno));
		return ret;
	}
	for (int s = 0; s < cfg->step_count; s++) {
		int k = -1;

		for (int j = 0; j < g->rig.pattern_count; j++)
			if (g->fit_step[j] == s)
				k = j;
		if (k >= 0)
			ret = pearl_fit_render_frame(&g->rig, &r->pearl, &r->blur, k,
						     g->background_rgb[k], &frame);
		else
			ret = render_silhouette(g, r, s, &frame);
		if (ret) {
			snprintf(err, err_len, "%s: cannot render the %s frame: %s", r->name,
				 cfg->patterns[cfg->steps[s].pattern].name, strerror(-ret));
			break;
		}
		snprintf(path, sizeof(path), "%s/%s.png", sub, cfg->patterns[cfg->steps[s].pattern].name);
		ret = image_write_8bit(&frame, path, err, err_len);
		if (ret)
			break;
		r->written++;
	}
	image_free(&frame);
	return ret;
}

/* Read a reference's frames back from its PNGs and grade them as pearlrig grade does. */
static int grade_ref(const struct grader *g, const char *dir, struct ref *r, char *err,
		     size_t err_len)
{
	const struct rig_config *cfg = g->cfg;
	struct image frames[RIG_MAX_STEPS];
	const struct image *ptrs[RIG_MAX_STEPS];
	int loaded = 0, ret = 0;

	memset(frames, 0, sizeof(frames));
	for (int s = 0; s < cfg->step_count; s++) {
		char path[RIG_PATH_LEN + 256];

		snprintf(path, sizeof(path), "%s/%s/%s.png", dir, r->name,
			 cfg->patterns[cfg->steps[s].pattern].name);
		ret = image_read_8bit(&frames[s], path, err, err_len);
		if (ret)
			goto out_free;
		loaded++;
		ptrs[s] = &frames[s];
	}
	ret = grader_grade_frames(g, ptrs, cfg->step_count, GRADER_SOURCE_8BIT, NULL, NULL,
				  &r->result);
	if (ret)
		snprintf(err, err_len, "%s: %s", r->name, r->result.reason);
out_free:
	for (int s = 0; s < loaded; s++)
		image_free(&frames[s]);
	return ret;
}

static void ini_vec3(FILE *f, const char *key, const double v[3])
{
	fprintf(f, "%s = %.9g, %.9g, %.9g\n", key, v[0], v[1], v[2]);
}

static int write_manifest(const struct grader *g, const char *dir, const struct ref *refs,
			  int count, char *err, size_t err_len)
{
	const struct grade_table *t = &g->table;
	char path[RIG_PATH_LEN + 64], tmp[RIG_PATH_LEN + 80];
	FILE *f;
	int ret;

	snprintf(path, sizeof(path), "%s/%s", dir, GRADER_REFERENCES_FILE);
	snprintf(tmp, sizeof(tmp), "%s.tmp", path);
	f = fopen(tmp, "w");
	if (!f) {
		ret = -errno;
		snprintf(err, err_len, "%s: %s", tmp, strerror(errno));
		return ret;
	}
	fprintf(f, "# Written by pearlrig references: reference pearls at the grade table's class\n"
		   "# bounds, rendered under the rig's plan (DIR/<reference>/<pattern>.png) and graded\n"
		   "# from those files. pearlrig grade --references DIR reads the fitted values.\n"
		   "# rendered_*: as rendered (blemish_density_per_mm2: the spots the fit can see, per\n"
		   "# mm2; rendered_surface_density_per_mm2: the renderer's density over the whole\n"
		   "# surface). fitted_*: as graded, each with its standard error.\n"
		   "[references]\nrig = %s\ntable = %s\ncount = %d\n", g->cfg->path, g->table_path,
		count);
	for (int i = 0; i < count; i++) {
		const struct ref *r = &refs[i];
		const struct grader_result *res = &r->result;

		fprintf(f, "\n[reference %s]\n", r->name);
		fprintf(f, "grade = %s\n", t->grade[r->intended.grade].name);
		fprintf(f, "factor = %s\nbound_class = %s\nbound = %.9g\nside = %s\n", r->factor,
			!strcmp(r->factor, "luster") ? t->luster[r->bound_class].name :
						       t->surface[r->bound_class].name,
			r->bound, r->inside ? "in" : "out");
		fprintf(f, "frames = %s\n", r->name);
		fprintf(f, "rendered_luster = %s\nrendered_surface = %s\n",
			t->luster[r->intended.luster].name, t->surface[r->intended.surface].name);
		fprintf(f, "rendered_diameter_mm = %.9g\n", r->pearl.diameter_mm);
		ini_vec3(f, "rendered_albedo", r->inputs.albedo_rgb);
		fprintf(f, "rendered_interference_strength = %.9g\n", r->pearl.interference_strength);
		fprintf(f, "rendered_aragonite_nm = %.9g\n", r->pearl.tables->nacre.aragonite_nm);
		fprintf(f, "rendered_roughness_m = %.9g\nrendered_ln_m = %.9g\n", r->pearl.roughness_m,
			log(r->pearl.roughness_m));
		fprintf(f, "rendered_blur_growth = %.9g\nrendered_blur_strength = %.9g\n",
			r->blur.growth, r->blur.strength);
		fprintf(f, "rendered_grain_strength_rad = %.9g\n", r->pearl.grain_strength);
		fprintf(f, "rendered_blemish_density_per_mm2 = %.9g\n", r->visible_density);
		fprintf(f, "rendered_surface_density_per_mm2 = %.9g\nrendered_seed = %llu\n",
			r->pearl.blemish_density_per_mm2, (unsigned long long)r->pearl.seed);
		fprintf(f, "status = %s\nfit_status = %s\n", res->graded ? "graded" : "ungradable",
			res->status_name[0] ? res->status_name : "none");
		if (!res->graded)
			fprintf(f, "reason = %s\n", res->reason);
		if (res->graded)
			fprintf(f, "fitted_grade = %s\nfitted_confidence = %.6g\n",
				t->grade[res->grade.grade].name, res->confidence);
		if (res->fitted) {
			for (int p = 0; p < FIT_PARAM_COUNT; p++) {
				const char *name = pearl_fit_param_name((enum pearl_fit_param_id)p);

				fprintf(f, "fitted_%s = %.9g\nfitted_%s_stderr = %.9g\n", name,
					res->fit.param[p].value, name, res->fit.param[p].stderr_);
			}
			fprintf(f, "fitted_ln_m = %.9g\nfitted_ln_m_stderr = %.9g\n",
				log(res->inputs.roughness_m), res->ln_m_stderr);
			fprintf(f, "fitted_reduced_chi2 = %.9g\n", res->fit.reduced_chi2);
		}
	}
	if (fflush(f) || fsync(fileno(f))) {
		ret = -errno;
		fclose(f);
		goto out_unlink;
	}
	if (fclose(f)) {
		ret = -errno;
		goto out_unlink;
	}
	if (rename(tmp, path)) {
		ret = -errno;
		goto out_unlink;
	}
	return 0;
out_unlink:
	snprintf(err, err_len, "%s: %s", path, strerror(-ret));
	unlink(tmp);
	return ret;
}

static void print_ref(const struct grader *g, const struct ref *r, bool json, bool first)
{
	const struct grade_table *t = &g->table;
	const struct grader_result *res = &r->result;

	if (!json) {
		printf("%-28s intended %-4s", r->name, t->grade[r->intended.grade].name);
		if (res->graded)
			printf(" graded %-4s ln_m %.3f -> %.3f +- %.3f, spots %.4f -> %.4f +- %.4f /mm2, "
			       "chi2 %.2f\n", t->grade[res->grade.grade].name,
			       log(r->pearl.roughness_m), log(res->inputs.roughness_m),
			       res->ln_m_stderr, r->visible_density,
			       res->inputs.blemish_density_per_mm2,
			       res->fit.param[FIT_BLEMISH_DENSITY_PER_MM2].stderr_,
			       res->fit.reduced_chi2);
		else
			printf(" ungradable (%s)\n", res->reason);
		return;
	}
	printf("%s{\"name\":\"%s\",\"factor\":\"%s\",\"side\":\"%s\",\"bound\":%.9g,"
	       "\"intended\":\"%s\",\"rendered\":{\"ln_m\":%.9g,\"blemish_density_per_mm2\":%.9g},"
	       "\"result\":", first ? "" : ",", r->name, r->factor, r->inside ? "in" : "out",
	       r->bound, t->grade[r->intended.grade].name, log(r->pearl.roughness_m),
	       r->visible_density);
	grader_print_json(stdout, g, res, NULL);
	putchar('}');
}

int cmd_references(int argc, char **argv)
{
	enum { O_RIG = 256, O_OUT, O_FORMAT };
	static const struct option longopts[] = {
		{ "rig", required_argument, NULL, O_RIG },
		{ "out", required_argument, NULL, O_OUT },
		{ "format", required_argument, NULL, O_FORMAT },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	const char *rig_path = NULL, *out = NULL;
	struct rig_config *cfg = NULL;
	struct grader *g = NULL;
	struct ref *refs = NULL;
	char err[2048], cache_buf[4096];
	int c, ret, count = 0, graded = 0, json = 0, exit_code = PEARLRIG_EXIT_OK;

	optind = 1;
	while ((c = cli_getopt("references", argc, argv, ":h", longopts)) != -1) {
		switch (c) {
		case 'h':
			fputs(references_usage, stdout);
			return PEARLRIG_EXIT_OK;
		case O_RIG:
			rig_path = optarg;
			break;
		case O_OUT:
			out = optarg;
			break;
		case O_FORMAT:
			if (strcmp(optarg, "json") && strcmp(optarg, "text")) {
				cli_error("references", "--format '%s': use text or json", optarg);
				return PEARLRIG_EXIT_BAD_INPUT;
			}
			json = !strcmp(optarg, "json");
			break;
		default:
			return PEARLRIG_EXIT_BAD_INPUT;
		}
	}
	if (cli_reject_positional("references", argc, argv))
		return PEARLRIG_EXIT_BAD_INPUT;
	if (!rig_path || !out || !*out) {
		cli_error("references", "%s is required (see --help)",
			  !rig_path ? "--rig FILE" : "--out DIR");
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	ret = station_load_config("references", rig_path, &cfg);
	if (ret)
		return ret;
	for (int i = 0; i < cfg->step_count; i++)
		for (int j = 0; j < i; j++)
			if (cfg->steps[i].pattern == cfg->steps[j].pattern) {
				cli_error("references", "%s: pattern %s is in the plan twice: a "
					  "reference holds one image per pattern", cfg->path,
					  cfg->patterns[cfg->steps[i].pattern].name);
				exit_code = PEARLRIG_EXIT_BAD_INPUT;
				goto out_free;
			}
	if (mkdir(out, 0777) && errno != EEXIST) {
		cli_error("references", "--out %s: %s", out, strerror(errno));
		exit_code = PEARLRIG_EXIT_BAD_INPUT;
		goto out_free;
	}
	ret = grader_open(&g, cfg, cli_cache_dir(cache_buf, sizeof(cache_buf)), err, sizeof(err));
	if (ret) {
		cli_error("references", "%s", err);
		exit_code = ret == -EINVAL ? PEARLRIG_EXIT_BAD_INPUT : PEARLRIG_EXIT_INTERNAL;
		goto out_free;
	}
	refs = calloc(4 * GRADE_MAX_CLASSES, sizeof(*refs));
	if (!refs) {
		exit_code = PEARLRIG_EXIT_INTERNAL;
		goto out_free;
	}
	ret = add_refs(g, refs, &count);
	if (ret) {
		cli_error("references", "cannot place the references' spots: %s", strerror(-ret));
		exit_code = PEARLRIG_EXIT_INTERNAL;
		goto out_free;
	}
	if (json)
		putchar('[');
	for (int i = 0; i < count; i++) {
		struct ref *r = &refs[i];

		ret = pearl_fit_visible_blemish_density(&g->rig, &r->pearl, &r->visible_density);
		if (ret) {
			cli_error("references", "%s: visible spots: %s", r->name, strerror(-ret));
			exit_code = PEARLRIG_EXIT_INTERNAL;
			goto out_free;
		}
		memset(&r->inputs, 0, sizeof(r->inputs));
		r->inputs.diameter_mm = r->pearl.diameter_mm;
		r->inputs.shape = SHAPE_ROUND;
		for (int k = 0; k < 3; k++)
			r->inputs.albedo_rgb[k] = r->pearl.body_rgb[k] * r->pearl.diffuse_strength;
		grader_body_rgb_normal(g, r->pearl.tables->nacre.aragonite_nm,
				       r->inputs.interference_rgb);
		for (int k = 0; k < 3; k++)
			r->inputs.interference_rgb[k] *= r->pearl.interference_strength;
		r->inputs.roughness_m = r->pearl.roughness_m;
		r->inputs.blemish_density_per_mm2 = r->visible_density;
		grade_classify(&g->table, &r->inputs, &r->intended);

		ret = write_frames(g, out, r, err, sizeof(err));
		if (!ret)
			ret = grade_ref(g, out, r, err, sizeof(err));
		if (ret) {
			cli_error("references", "%s", err);
			exit_code = ret == -ENOMEM ? PEARLRIG_EXIT_INTERNAL : PEARLRIG_EXIT_FAILED;
			goto out_free;
		}
		graded += r->result.graded;
		print_ref(g, r, json, i == 0);
		fflush(stdout);
	}
	if (json)
		puts("]");
	ret = write_manifest(g, out, refs, count, err, sizeof(err));
	if (ret) {
		cli_error("references", "%s", err);
		exit_code = PEARLRIG_EXIT_FAILED;
		goto out_free;
	}
	fprintf(stderr, "pearlrig references: %d references (%d graded) in %s/%s\n", count, graded,
		out, GRADER_REFERENCES_FILE);
	if (!graded) {
		cli_error("references", "no reference could be graded under this plan");
		exit_code = PEARLRIG_EXIT_FAILED;
	}
out_free:
	free(refs);
	grader_close(g);
	free(cfg);
	return exit_code;
}
