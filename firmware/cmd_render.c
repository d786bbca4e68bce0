/* pearlrig render: a synthetic pearl, its component images, and a pearl placed into a photo. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>

#include "cli.h"
#include "commands.h"
#include "composite.h"
#include "image.h"
#include "nacre.h"
#include "pearl_file.h"
#include "pearl_preset.h"
#include "render.h"
#include "render_controls.h"
#include "render_quality.h"

static const char render_usage[] =
	"Usage: pearlrig render [--pearl FILE.ini | --preset NAME] [--size W[xH]]\n"
	"                       [--light AZ,EL[,POWER]]... [--illuminant NAME]\n"
	"                       [--depth X] [--luster X] [--grain X] [--body-color R,G,B]\n"
	"                       [--aragonite-nm N] [--env FILE.hdr|.pfm] [--seed N] [--exposure X]\n"
	"                       [--out FILE.png|.jpg] [--pfm FILE.pfm] [--components DIR]\n"
	"                       [--onto PHOTO --at X,Y --diameter PX]\n"
	"                       [--blur layered|mc|off] [--tolerance DE [--explain]]\n"
	"                       [--cache-dir DIR | --no-cache] [--list-presets]\n"
	"\n"
	"Renders a pearl as the model's component images (diffuse, interference, highlight,\n"
	"mirror, blur, texture) and their composite.\n"
	"\n"
	"  --pearl FILE     a pearl description (INI; see docs/model.md) | --preset NAME\n"
	"  --size W[xH]     image size in pixels (default 512)\n"
	"  --light AZ,EL[,POWER]  a distant light: EL degrees from the camera axis (0 = from the\n"
	"                   camera), AZ degrees around it (0 = image right, 90 = image up),\n"
	"                   POWER its irradiance (default 1); repeat for more (at most 16).\n"
	"                   Default: one light at 45,30\n"
	"  --illuminant     the lights' spectrum: E, D65 (default), A, LED-B3, LED-B5\n"
	"  --depth, --luster, --grain   the paper's controls in [0, 1]\n"
	"  --body-color R,G,B   body colour, linear RGB in [0, 1]\n"
	"  --aragonite-nm N tablet thickness in nm: the interference colour\n"
	"  --env FILE       surroundings for the mirror: a lat-long Radiance .hdr or PFM image\n"
	"                   (centre column looks along -z, top row straight up; see render.h)\n"
	"  --seed N         texture seed (grain and blemishes)\n"
	"  --exposure X     scale applied to written images (default 1)\n"
	"  --out FILE       the composite as 8-bit sRGB PNG (with alpha) or JPEG\n"
	"  --pfm FILE       the composite as linear float RGB (Portable FloatMap)\n"
	"  --components DIR DIR/<name>.pfm and DIR/<name>.png for every component and composite\n"
	"  --onto PHOTO     place the pearl into PHOTO at --at X,Y (pixels) with --diameter PX,\n"
	"                   with a soft contact shadow; written to --out\n"
	"  --blur METHOD    the subsurface glow: layered (default: the fast approximation), mc\n"
	"                   (the Monte Carlo BRDF table, built once and cached) or off\n"
	"  --tolerance DE   pick the cheapest configuration (wavelengths, table angles, periods,\n"
	"                   disorder samples, interference, blur, texture, highlight tint,\n"
	"                   supersampling) whose error against the converged reference render of\n"
	"                   this scene stays within DE (CIEDE2000, mean and 95th percentile over\n"
	"                   the pearl's pixels); the reference is built once and cached.\n"
	"                   Overrides --blur\n"
	"  --explain        with --tolerance: print on stderr the candidates, their measured\n"
	"                   error and cost, and what was chosen\n";

#define MAX_PATH_LEN 4096

struct render_args {
	const char *pearl_path, *preset;
	const char *out_path, *pfm_path, *components_dir;
	const char *onto_path, *env_path;
	double at_xy[2], onto_diameter_px;
	int have_at, have_diameter;
	double exposure;
	int light_count;
	struct render_light lights[RENDER_MAX_LIGHTS];
	struct illuminant light_spectrum;
	/* overrides: NaN = not given */
	double depth, luster, grain, aragonite_nm;
	double body_rgb[3];
	int have_body, have_seed, width, height;
	uint64_t seed;
	enum blur_method blur;
	double tolerance; /* 0: no search */
	int explain;
	const char *cache_dir;
	char cache_buf[MAX_PATH_LEN];
};

/* "a,b[,c...]": exactly min..max numbers. Returns the count or -EINVAL. */
static int parse_list(const char *option, const char *text, double *v, int min, int max)
{
	const char *p = text;
	int n = 0;

	for (;;) {
		char *end;

		if (n == max)
			goto out_bad;
		errno = 0;
		v[n] = strtod(p, &end);
		if (end == p || errno || !isfinite(v[n]))
			goto out_bad;
		n++;
		if (*end == '\0')
			break;
		if (*end != ',')
			goto out_bad;
		p = end + 1;
	}
	if (n >= min)
		return n;
out_bad:
	cli_error("render", "%s: '%s' is not %d%s comma-separated numbers", option, text, min,
		  min == max ? "" : " or more");
	return -EINVAL;
}

static int parse_size(const char *text, int *w, int *h)
{
	char *end;
	long a, b;

	errno = 0;
	a = strtol(text, &end, 10);
	b = a;
	if (!errno && *end == 'x')
		b = strtol(end + 1, &end, 10);
	if (errno || *end || a < 8 || b < 8 || a > 8192 || b > 8192) {
		cli_error("render", "--size: '%s' is not W or WxH with 8 <= W, H <= 8192", text);
		return -EINVAL;
	}
	*w = (int)a;
	*h = (int)b;
	return 0;
}

static int parse_light(const char *text, struct render_args *a)
{
	double v[3] = { 0, 0, 1.0 };
	int n = parse_list("--light", text, v, 2, 3);
	struct render_light *l;

	if (n < 0)
		return -EINVAL;
	if (a->light_count == RENDER_MAX_LIGHTS) {
		cli_error("render", "--light: at most %d lights", RENDER_MAX_LIGHTS);
		return -EINVAL;
	}
	if (v[1] < 0.0 || v[1] > 180.0 || v[2] < 0.0 || v[2] > 1e6) {
		cli_error("render", "--light: '%s': EL must be in [0, 180] degrees and POWER in "
			  "[0, 1e6]", text);
		return -EINVAL;
	}
	l = &a->lights[a->light_count++];
	l->az_deg = v[0];
	l->el_deg = v[1];
	l->power = v[2];
	return 0;
}

/* One line per preset: name and description. */
static void print_presets(const char *indent)
{
	for (int i = 0; pearl_preset_name(i); i++)
		printf("%s%-18s %s\n", indent, pearl_preset_name(i), pearl_preset_description(i));
}

static int parse_render_args(int argc, char **argv, struct render_args *a)
{
	enum { O_PEARL = 256, O_PRESET, O_SIZE, O_LIGHT, O_ILLUM, O_DEPTH, O_LUSTER, O_GRAIN,
	       O_BODY, O_ARAG, O_SEED, O_EXPOSURE, O_OUT, O_PFM, O_COMPONENTS, O_ONTO, O_AT,
	       O_DIAMETER, O_CACHE, O_NO_CACHE, O_LIST, O_ENV, O_BLUR, O_TOL, O_EXPLAIN };
	static const struct option longopts[] = {
		{ "pearl", required_argument, NULL, O_PEARL },
		{ "preset", required_argument, NULL, O_PRESET },
		{ "size", required_argument, NULL, O_SIZE },
		{ "light", required_argument, NULL, O_LIGHT },
		{ "illuminant", required_argument, NULL, O_ILLUM },
		{ "depth", required_argument, NULL, O_DEPTH },
		{ "luster", required_argument, NULL, O_LUSTER },
		{ "grain", required_argument, NULL, O_GRAIN },
		{ "body-color", required_argument, NULL, O_BODY },
		{ "aragonite-nm", required_argument, NULL, O_ARAG },
		{ "seed", required_argument, NULL, O_SEED },
		{ "exposure", required_argument, NULL, O_EXPOSURE },
		{ "out", required_argument, NULL, O_OUT },
		{ "pfm", required_argument, NULL, O_PFM },
		{ "components", required_argument, NULL, O_COMPONENTS },
		{ "onto", required_argument, NULL, O_ONTO },
		{ "at", required_argument, NULL, O_AT },
		{ "diameter", required_argument, NULL, O_DIAMETER },
		{ "cache-dir", required_argument, NULL, O_CACHE },
		{ "no-cache", no_argument, NULL, O_NO_CACHE },
		{ "list-presets", no_argument, NULL, O_LIST },
		{ "env", required_argument, NULL, O_ENV },
		{ "blur", required_argument, NULL, O_BLUR },
		{ "tolerance", required_argument, NULL, O_TOL },
		{ "explain", no_argument, NULL, O_EXPLAIN },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	int c, bad = 0;

	memset(a, 0, sizeof(*a));
	a->depth = a->luster = a->grain = a->aragonite_nm = NAN;
	a->exposure = 1.0;
	a->width = a->height = 512;
	illuminant_from_name(&a->light_spectrum, "D65");
	a->cache_dir = cli_cache_dir(a->cache_buf, sizeof(a->cache_buf));

	optind = 1;
	while (!bad && (c = cli_getopt("render", argc, argv, ":h", longopts)) != -1) {
		switch (c) {
		case O_PEARL:
			a->pearl_path = optarg;
			break;
		case O_PRESET:
			a->preset = optarg;
			break;
		case O_SIZE:
			bad = parse_size(optarg, &a->width, &a->height);
			break;
		case O_LIGHT:
			bad = parse_light(optarg, a);
			break;
		case O_ILLUM:
			bad = illuminant_from_name(&a->light_spectrum, optarg);
			if (bad)
				cli_error("render", "--illuminant: '%s' is not E, D65, A, LED-B3 or "
					  "LED-B5", optarg);
			break;
		case O_DEPTH:
			bad = cli_parse_double("render", "--depth", optarg, 0, 1, &a->depth);
			break;
		case O_LUSTER:
			bad = cli_parse_double("render", "--luster", optarg, 0, 1, &a->luster);
			break;
		case O_GRAIN:
			bad = cli_parse_double("render", "--grain", optarg, 0, 1, &a->grain);
			break;
		case O_BODY:
			bad = parse_list("--body-color", optarg, a->body_rgb, 3, 3) < 0;
			for (int i = 0; !bad && i < 3; i++) {
				if (a->body_rgb[i] < 0.0 || a->body_rgb[i] > 1.0) {
					cli_error("render", "--body-color: '%s': each channel must be "
						  "in [0, 1] (linear RGB)", optarg);
					bad = 1;
				}
			}
			a->have_body = 1;
			break;
		case O_ARAG:
			bad = cli_parse_double("render", "--aragonite-nm", optarg, 50, 5000,
					       &a->aragonite_nm);
			break;
		case O_SEED:
			bad = cli_parse_u64("render", "--seed", optarg, &a->seed);
			a->have_seed = 1;
			break;
		case O_EXPOSURE:
			bad = cli_parse_double("render", "--exposure", optarg, 0, 1e6, &a->exposure);
			break;
		case O_OUT:
			a->out_path = optarg;
			break;
		case O_PFM:
			a->pfm_path = optarg;
			break;
		case O_COMPONENTS:
			a->components_dir = optarg;
			break;
		case O_ONTO:
			a->onto_path = optarg;
			break;
		case O_AT:
			bad = parse_list("--at", optarg, a->at_xy, 2, 2) < 0;
			a->have_at = 1;
			break;
		case O_DIAMETER:
			bad = cli_parse_double("render", "--diameter", optarg, 4, 8192,
					       &a->onto_diameter_px);
			a->have_diameter = 1;
			break;
		case O_ENV:
			a->env_path = optarg;
			break;
		case O_BLUR:
			bad = blur_method_from_name(optarg, &a->blur) != 0;
			if (bad)
				cli_error("render", "--blur: '%s' is not layered, mc or off", optarg);
			break;
		case O_TOL:
			bad = cli_parse_double("render", "--tolerance", optarg, 0.01, 100,
					       &a->tolerance);
			break;
		case O_EXPLAIN:
			a->explain = 1;
			break;
		case O_CACHE:
			a->cache_dir = optarg;
			break;
		case O_NO_CACHE:
			a->cache_dir = NULL;
			break;
		case O_LIST:
			print_presets("");
			return 1;
		case 'h':
			fputs(render_usage, stdout);
			printf("\nPresets:\n");
			print_presets("  ");
			return 1;
		default:
			bad = 1;
		}
	}
	if (bad)
		return -EINVAL;
	if (cli_reject_positional("render", argc, argv))
		return -EINVAL;
	if (a->pearl_path && a->preset) {
		cli_error("render", "--pearl and --preset exclude each other");
		return -EINVAL;
	}
	if (a->onto_path && (!a->have_at || !a->have_diameter || !a->out_path)) {
		cli_error("render", "--onto needs --at X,Y, --diameter PX and --out FILE");
		return -EINVAL;
	}
	if (!a->onto_path && (a->have_at || a->have_diameter)) {
		cli_error("render", "--at and --diameter only go with --onto PHOTO");
		return -EINVAL;
	}
	if (a->explain && !(a->tolerance > 0)) {
		cli_error("render", "--explain goes with --tolerance DE");
		return -EINVAL;
	}
	if (!a->out_path && !a->pfm_path && !a->components_dir) {
		cli_error("render", "nothing to write: give --out, --pfm or --components");
		return -EINVAL;
	}
	return 0;
}

/* Defaults, then preset or pearl file, then the command line's overrides. */
static int build_scene(const struct render_args *a, struct render_scene *scene,
		       struct nacre *nacre)
{
	char err[512];

	render_scene_default(scene);
	nacre_default(nacre);
	if (a->preset && pearl_preset_apply(a->preset, scene, nacre)) {
		cli_error("render", "--preset: unknown preset '%s' (see --list-presets)", a->preset);
		return -EINVAL;
	}
	if (a->pearl_path && pearl_file_load(a->pearl_path, scene, nacre, err, sizeof(err))) {
		cli_error("render", "--pearl %s", err);
		return -EINVAL;
	}
	if (!isnan(a->depth))
		render_control_depth(scene, a->depth);
	if (!isnan(a->luster))
		render_control_luster(scene, a->luster);
	if (!isnan(a->grain))
		render_control_grain(scene, a->grain);
	if (a->have_body)
		memcpy(scene->pearl.body_rgb, a->body_rgb, sizeof(a->body_rgb));
	if (!isnan(a->aragonite_nm))
		nacre->aragonite_nm = a->aragonite_nm;
	if (a->have_seed)
		scene->pearl.seed = a->seed;
	if (a->light_count > 0) {
		scene->light_count = a->light_count;
		memcpy(scene->lights, a->lights, sizeof(a->lights));
	}
	for (int i = 0; i < scene->light_count; i++)
		scene->lights[i].spectrum = a->light_spectrum;
	scene->camera.width = a->width;
	scene->camera.height = a->height;
	if (a->onto_path) {
		/* render just big enough for the requested diameter */
		int side = (int)ceil(a->onto_diameter_px / scene->camera.fill) + 2;

		scene->camera.width = scene->camera.height = side;
	}
	if (nacre_validate(nacre, err, sizeof(err))) {
		cli_error("render", "the pearl's nacre: %s", err);
		return -EINVAL;
	}
	return 0;
}

/* Copy with exposure; 3 or 4 channels as the source; alpha untouched. */
static int exposed_copy(const struct image *src, double exposure, struct image *dst)
{
	int ret = image_init(dst, src->width, src->height, src->channels);
	size_t n = (size_t)src->width * src->height;

	if (ret)
		return ret;
	for (size_t i = 0; i < n; i++)
		for (int c = 0; c < src->channels; c++)
			dst->pixels[i * src->channels + c] =
				c < 3 ? (float)(exposure * src->pixels[i * src->channels + c]) :
					src->pixels[i * src->channels + c];
	return 0;
}

static int write_pfm_rgb(const struct image *img, double exposure, const char *path)
{
	struct image rgb;
	size_t n = (size_t)img->width * img->height;
	int ret = image_init(&rgb, img->width, img->height, 3);

	if (ret)
		return ret;
	for (size_t i = 0; i < n; i++)
		for (int c = 0; c < 3; c++)
			rgb.pixels[i * 3 + c] = (float)(exposure * img->pixels[i * img->channels + c]);
	ret = image_write_pfm(&rgb, path);
	image_free(&rgb);
	if (ret)
		cli_error("render", "cannot write %s: %s", path, strerror(-ret));
	return ret;
}

static int write_8bit(const struct image *img, double exposure, const char *path)
{
	struct image copy;
	char err[512];
	int ret = exposed_copy(img, exposure, &copy);

	if (ret)
		return ret;
	ret = image_write_8bit(&copy, path, err, sizeof(err));
	image_free(&copy);
	if (ret)
		cli_error("render", "%s", err);
	return ret;
}

static int write_components(const struct render_output *out, const char *dir, double exposure)
{
	char path[MAX_PATH_LEN];
	int ret = 0;

	if (mkdir(dir, 0755) != 0 && errno != EEXIST) {
		cli_error("render", "--components %s: %s", dir, strerror(errno));
		return -errno;
	}
	for (int c = 0; c <= RENDER_COMPONENT_COUNT && !ret; c++) {
		const struct image *img = c < RENDER_COMPONENT_COUNT ? &out->component[c] :
			&out->composite;
		const char *name = c < RENDER_COMPONENT_COUNT ? render_component_name(c) :
			"composite";

		if (!img->pixels)
			continue;
		snprintf(path, sizeof(path), "%s/%s.pfm", dir, name);
		ret = write_pfm_rgb(img, exposure, path);
		if (!ret) {
			snprintf(path, sizeof(path), "%s/%s.png", dir, name);
			ret = write_8bit(img, exposure, path);
		}
	}
	return ret;
}

static int place_onto_photo(const struct render_args *a, const struct render_output *out)
{
	struct image photo;
	char err[512];
	const struct image *pearl = &out->composite;
	int ret = image_read_8bit(&photo, a->onto_path, err, sizeof(err));

	if (ret) {
		cli_error("render", "--onto %s", err);
		return -EINVAL;
	}
	composite_contact_shadow(&photo, a->at_xy[0], a->at_xy[1], a->onto_diameter_px, 0.55);
	composite_over(&photo, pearl, (int)lround(a->at_xy[0] - 0.5 * pearl->width),
		       (int)lround(a->at_xy[1] - 0.5 * pearl->height), a->exposure);
	ret = image_write_8bit(&photo, a->out_path, err, sizeof(err));
	if (ret)
		cli_error("render", "%s", err);
	image_free(&photo);
	return ret;
}

/* --pfm and --components always hold the pearl alone; --out holds the photo with --onto. */
static int write_outputs(const struct render_args *a, const struct render_output *out)
{
	if (a->components_dir && write_components(out, a->components_dir, a->exposure))
		return PEARLRIG_EXIT_FAILED;
	if (a->pfm_path && write_pfm_rgb(&out->composite, a->exposure, a->pfm_path))
		return PEARLRIG_EXIT_FAILED;
	if (a->onto_path)
		return place_onto_photo(a, out) == 0 ? PEARLRIG_EXIT_OK : PEARLRIG_EXIT_FAILED;
	if (a->out_path && write_8bit(&out->composite, a->exposure, a->out_path))
		return PEARLRIG_EXIT_FAILED;
	return PEARLRIG_EXIT_OK;
}

/* --tolerance: measure the knobs on a proxy of this scene and walk to the cheapest
 * configuration within the tolerance, verified against the reference (render_quality.h). */
static int choose_quality(const struct render_args *a, const struct nacre *nacre,
			  const struct render_scene *scene, struct render_quality *q)
{
	struct render_quality ref;
	struct render_quality_ladder *ld = malloc(sizeof(*ld));
	struct render_quality_choice ch;
	FILE *explain = a->explain ? stderr : NULL;
	int ret;

	if (!ld)
		return -ENOMEM;
	render_quality_reference(&ref);
	ret = render_quality_ladder_measure(nacre, scene, &ref, a->cache_dir, explain, ld);
	if (!ret)
		ret = render_quality_pick(ld, a->tolerance, nacre, scene, a->cache_dir, 1, explain,
					  &ch);
	free(ld);
	if (ret) {
		cli_error("render", "--tolerance: the search failed: %s", strerror(-ret));
		return ret;
	}
	*q = ch.quality;
	fprintf(stderr, "pearlrig render: --tolerance %g: measured dE2000 mean %.3f p95 %.3f, "
		"predicted cost %.2f s%s\n", a->tolerance, ch.measured_mean, ch.measured_p95,
		ch.cost_s, ch.met ? "" : " (not met: the reference)");
	return 0;
}

/* A lat-long environment: Radiance .hdr or PFM by extension. */
static int load_environment(const char *path, struct image *env)
{
	const char *dot = strrchr(path, '.');
	char err[512];
	int ret;

	if (dot && !strcasecmp(dot, ".hdr")) {
		ret = image_read_hdr(env, path, err, sizeof(err));
	} else if (dot && !strcasecmp(dot, ".pfm")) {
		ret = image_read_pfm(env, path, err, sizeof(err));
		if (!ret && env->channels != 3) {
			image_free(env);
			snprintf(err, sizeof(err), "%s: a grey PFM; the environment must be colour (PF)",
				 path);
			ret = -EINVAL;
		}
	} else {
		snprintf(err, sizeof(err), "%s: not a .hdr or .pfm file", path);
		ret = -EINVAL;
	}
	if (ret)
		cli_error("render", "--env %s", err);
	return ret;
}

int cmd_render(int argc, char **argv)
{
	struct render_args a;
	struct render_scene scene;
	struct render_context *ctx = NULL;
	struct render_output out;
	struct image env = { 0 };
	struct nacre nacre;
	struct render_quality q;
	struct render_quality_setup *setup;
	int ret, status = PEARLRIG_EXIT_INTERNAL;

	ret = parse_render_args(argc, argv, &a);
	if (ret)
		return ret > 0 ? PEARLRIG_EXIT_OK : PEARLRIG_EXIT_BAD_INPUT;
	if (build_scene(&a, &scene, &nacre))
		return PEARLRIG_EXIT_BAD_INPUT;

	/* an unreadable photo is bad input: say so before the tables are built */
	if (a.onto_path) {
		struct image probe;
		char err[512];

		if (image_read_8bit(&probe, a.onto_path, err, sizeof(err))) {
			cli_error("render", "--onto %s", err);
			return PEARLRIG_EXIT_BAD_INPUT;
		}
		image_free(&probe);
	}

	if (a.env_path) {
		if (load_environment(a.env_path, &env))
			return PEARLRIG_EXIT_BAD_INPUT;
		scene.surroundings.kind = RENDER_SURROUNDINGS_IMAGE;
		scene.surroundings.image = &env;
	}

	render_quality_default(&q);
	q.blur = a.blur;
	if (a.tolerance > 0 && choose_quality(&a, &nacre, &scene, &q)) {
		image_free(&env);
		return PEARLRIG_EXIT_INTERNAL;
	}
	setup = malloc(sizeof(*setup));
	ret = setup ? render_quality_prepare(&q, &nacre, &scene, a.cache_dir, setup) : -ENOMEM;
	if (ret) {
		cli_error("render", "cannot build the tables: %s", strerror(-ret));
		free(setup);
		image_free(&env);
		return ret == -EINVAL ? PEARLRIG_EXIT_BAD_INPUT : PEARLRIG_EXIT_INTERNAL;
	}
	scene = setup->scene;

	ret = render_prepare(&scene, &ctx);
	if (ret) {
		cli_error("render", "cannot prepare the scene: %s", strerror(-ret));
		status = ret == -EINVAL ? PEARLRIG_EXIT_BAD_INPUT : PEARLRIG_EXIT_INTERNAL;
		goto out_free_tables;
	}
	ret = render_output_init(&out, &scene);
	if (ret)
		goto out_free_context;
	ret = render_components(ctx, &out);
	if (!ret && q.supersample > 1) {
		/* the composite supersampled; the components stay at one ray per pixel */
		struct image ss;

		ret = render_quality_render(setup, &ss);
		if (!ret) {
			image_free(&out.composite);
			out.composite = ss;
		}
	}
	if (ret) {
		cli_error("render", "rendering failed: %s", strerror(-ret));
		goto out_free_output;
	}
	status = write_outputs(&a, &out);
out_free_output:
	render_output_free(&out);
out_free_context:
	render_context_free(ctx);
out_free_tables:
	render_quality_setup_free(setup);
	free(setup);
	image_free(&env);
	return status;
}
