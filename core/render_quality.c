/* The speed–accuracy knobs, what a render at a given setting needs, the error of a render
 * against a reference, and the tolerance search (render_quality.h, issue 4). */
#include "render_quality.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "blur_layered.h"
#include "colour.h"
#include "table_cache.h"

#define BLUR_FIT_VERSION 1

/* Cost model, measured on this 2-core machine (docs/model.md, "Measured speed"): both nacre
 * tables at 81 wavelengths × 46 angles × 32 samples × 1000 periods take 8.9 s; a 512² frame
 * ≈ 17 ms per light; the layered fit 0.20 s (3 or 6 lobes at 9 angles, measured by make chart
 * under load). The MC table (K-facet estimator, single-precision walk): build/bench/bench_brdf
 * measures 1.19–1.21 M paths per CPU second at θ_in 30° and 20 periods (2.33–2.49 M/s on two
 * idle threads); a default table of 9 θ_in (0–80°, the grazing ones' paths longer) built on one
 * thread takes 0.97 CPU-s for 2·10^5 paths per angle at 10 periods and 2.01 s at 20 — 5.4·10^-8
 * CPU-s per path, angle and period, halved for the two cores (was 13.8 s for 9·10^6 paths at 10
 * periods, 1.53·10^-7, before the walk's rewrite). */
#define COST_TABLE_S (8.9 / (81.0 * 46 * 32 * 1000))
#define COST_MC_PATH_S (5.4e-8 / 2)       /* per path and angle and period */
#define COST_FIT_S 0.2
#define COST_PIXEL_S (0.017 / 262144)      /* per pixel and light */

void render_quality_default(struct render_quality *q)
{
	*q = (struct render_quality){
		.wavelength_step_nm = 5.0,
		.table_angles = 46,
		.periods = 0,
		.disorder_samples = 32,
		.interference = INTERFERENCE_PARTIAL,
		.blur = BLUR_METHOD_LAYERED,
		.blur_layers = 6,
		.mc_samples = 100000,
		.antialias = 1,
		.texture = 1,
		.coherent_tint = 1,
		.supersample = 1,
		.blur_fitted = 0,
	};
}

/* Converged: the tables at 2 nm, 91 angles (1°), every period, 128 realisations; the Monte
 * Carlo blur with 10^6 paths per incidence angle (the accurate model the layered one
 * approximates; ≈ 14 s once, then cached); 4 × 4 supersampling, so that sub-pixel texture
 * and highlights are averaged over the pixel as a camera does. */
void render_quality_reference(struct render_quality *q)
{
	render_quality_default(q);
	q->wavelength_step_nm = 2.0;
	q->table_angles = 91;
	q->disorder_samples = 128;
	q->blur = BLUR_METHOD_MC;
	q->mc_samples = 1000000;
	q->supersample = 4;
}

const char *interference_mode_name(enum interference_mode m)
{
	switch (m) {
	case INTERFERENCE_PARTIAL:
		return "partial";
	case INTERFERENCE_COHERENT:
		return "coherent";
	case INTERFERENCE_INCOHERENT:
		return "incoherent";
	}
	return "?";
}

const char *blur_method_name(enum blur_method b)
{
	switch (b) {
	case BLUR_METHOD_LAYERED:
		return "layered";
	case BLUR_METHOD_MC:
		return "mc";
	case BLUR_METHOD_OFF:
		return "off";
	}
	return "?";
}

int blur_method_from_name(const char *name, enum blur_method *b)
{
	if (!strcmp(name, "layered"))
		*b = BLUR_METHOD_LAYERED;
	else if (!strcmp(name, "mc"))
		*b = BLUR_METHOD_MC;
	else if (!strcmp(name, "off"))
		*b = BLUR_METHOD_OFF;
	else
		return -EINVAL;
	return 0;
}

static int periods_of(const struct render_quality *q, const struct nacre *n)
{
	return q->periods <= 0 || q->periods > n->periods ? n->periods : q->periods;
}

static int mc_periods_of(int periods)
{
	return periods < RENDER_QUALITY_MC_PERIODS ? periods : RENDER_QUALITY_MC_PERIODS;
}

int render_quality_uses_mc(const struct render_quality *q)
{
	return q->blur == BLUR_METHOD_MC || (q->blur == BLUR_METHOD_LAYERED && q->blur_fitted);
}

void render_quality_mc_params(const struct render_quality *q, const struct nacre *nacre,
			      const struct render_scene *scene, struct subsurface_mc_params *p)
{
	subsurface_mc_params_default(p);
	p->nacre = *nacre;
	p->nacre.periods = periods_of(q, nacre);
	p->periods = mc_periods_of(p->nacre.periods);
	p->sigma = scene->pearl.roughness_m / M_SQRT2; /* Beckmann m = √2 σ */
	p->samples = q->mc_samples;
}

int render_quality_table_spec(const struct render_quality *q, const struct nacre *nacre,
			      struct nacre *modelled, struct nacre_table_spec *spec)
{
	int err;

	*modelled = *nacre;
	modelled->periods = periods_of(q, nacre);
	nacre_table_spec_default(spec);
	err = wavelength_grid_init(&spec->grid, 380.0, 780.0, q->wavelength_step_nm);
	if (err)
		return err;
	spec->angle_count = q->table_angles;
	spec->samples = q->disorder_samples;
	spec->mode = q->interference == INTERFERENCE_COHERENT ? NACRE_TABLE_COHERENT :
		     q->interference == INTERFERENCE_INCOHERENT ? NACRE_TABLE_INCOHERENT :
								  NACRE_TABLE_PARTIAL;
	return 0;
}

int render_quality_fit_layered(const struct subsurface_mc_table *mc,
			       const struct render_scene *scene, int layers, const char *cache_dir,
			       struct render_blur *blur, int *built)
{
	const struct subsurface_mc_params *p = &mc->params;
	size_t cells = (size_t)p->theta_in_count * p->theta_out_bins * p->phi_out_bins;
	struct blur_layered_params start;
	struct blur_layered_fit_options opt;
	struct blur_layered_fit_result r;
	struct subsurface_mc_table sub = *mc;
	struct table_cache_key key;
	double got[3];
	int err;

	blur_layered_from_render(&scene->blur, scene->pearl.roughness_m, &start);
	start.layers = layers;
	table_cache_key_init(&key, "blurfit", BLUR_FIT_VERSION);
	table_cache_key_add_double(&key, p->nacre.aragonite_index);
	table_cache_key_add_double(&key, p->nacre.aragonite_nm);
	table_cache_key_add_double(&key, p->nacre.organic_index);
	table_cache_key_add_double(&key, p->nacre.organic_nm);
	table_cache_key_add_double(&key, p->nacre.nucleus_index);
	table_cache_key_add_u64(&key, (uint64_t)p->periods);
	table_cache_key_add_double(&key, p->sigma);
	table_cache_key_add_u64(&key, p->samples);
	table_cache_key_add_u64(&key, p->seed);
	table_cache_key_add_u64(&key, (uint64_t)p->theta_in_count);
	table_cache_key_add_u64(&key, (uint64_t)p->theta_out_bins);
	table_cache_key_add_u64(&key, (uint64_t)p->phi_out_bins);
	table_cache_key_add_u64(&key, (uint64_t)layers);
	table_cache_key_add_double(&key, start.growth);
	table_cache_key_add_double(&key, start.decay);
	table_cache_key_add_double(&key, start.strength);
	*built = 0;
	if (cache_dir && table_cache_load(cache_dir, "blurfit", &key, got, sizeof(got)) == 0)
		goto out;
	*built = 1;
	sub.brdf = malloc(sizeof(double) * cells);
	if (!sub.brdf)
		return -ENOMEM;
	err = render_mc_subsurface_brdf(mc, 8, sub.brdf);
	if (!err) {
		blur_layered_fit_options_default(&opt);
		opt.max_evaluations = 300;
		err = blur_layered_fit(&sub, &start, &opt, &r);
	}
	free(sub.brdf);
	if (err)
		return err;
	got[0] = r.params.growth;
	got[1] = r.params.decay;
	got[2] = r.params.strength;
	if (cache_dir)
		table_cache_store(cache_dir, "blurfit", &key, got, sizeof(got));
out:
	blur->model = RENDER_BLUR_LAYERED;
	blur->layers = layers;
	blur->growth = got[0];
	blur->decay = got[1];
	blur->strength = got[2];
	return 0;
}

int render_quality_prepare(const struct render_quality *q, const struct nacre *nacre,
			   const struct render_scene *scene, const char *cache_dir,
			   struct render_quality_setup *s)
{
	struct nacre_table_spec spec;
	int err, store_error;

	memset(s, 0, sizeof(*s));
	if (!(q->wavelength_step_nm > 0 && q->wavelength_step_nm <= 100) || q->table_angles < 2 ||
	    q->disorder_samples < 1 || q->supersample < 1 || q->supersample > 8 ||
	    (unsigned)q->interference > INTERFERENCE_INCOHERENT ||
	    (unsigned)q->blur > BLUR_METHOD_OFF ||
	    (q->blur == BLUR_METHOD_LAYERED && (q->blur_layers < 1 || q->blur_layers > 32)))
		return -EINVAL;
	s->quality = *q;
	err = render_quality_table_spec(q, nacre, &s->nacre, &spec);
	if (err)
		return err;
	err = nacre_tables_get(&s->nacre, &spec, cache_dir, &s->tables, &s->tables_source,
			       &store_error);
	if (err)
		return err;
	s->scene = *scene;
	s->scene.pearl.tables = &s->tables;
	if (render_quality_uses_mc(q)) {
		struct subsurface_mc_params mp;

		render_quality_mc_params(q, nacre, scene, &mp);
		err = subsurface_mc_table_get(&mp, cache_dir, &s->mc, &s->mc_source, &store_error);
		if (err)
			goto fail;
		s->have_mc = 1;
	}
	if (q->blur == BLUR_METHOD_OFF) {
		s->scene.mask &= ~RENDER_MASK(RENDER_BLUR);
	} else if (q->blur == BLUR_METHOD_MC) {
		s->scene.blur.model = RENDER_BLUR_MONTE_CARLO_TABLE;
		s->scene.blur.mc_table = &s->mc;
	} else if (q->blur_fitted) {
		err = render_quality_fit_layered(&s->mc, scene, q->blur_layers, cache_dir,
						 &s->scene.blur, &s->fit_built);
		if (err)
			goto fail;
	} else {
		s->scene.blur.model = RENDER_BLUR_LAYERED;
		s->scene.blur.layers = q->blur_layers;
	}
	if (!q->texture)
		s->scene.flags |= RENDER_FLAG_MEAN_TEXTURE;
	if (!q->coherent_tint)
		s->scene.flags |= RENDER_FLAG_UNTINTED_HIGHLIGHT;
	if (!q->antialias)
		s->scene.flags |= RENDER_FLAG_HARD_EDGE;
	s->scene.mask |= RENDER_MASK_COMPOSITE;
	return 0;
fail:
	render_quality_setup_free(s);
	return err;
}

void render_quality_setup_free(struct render_quality_setup *s)
{
	nacre_tables_free(&s->tables);
	if (s->have_mc)
		subsurface_mc_table_free(&s->mc);
	s->have_mc = 0;
}

int render_quality_render(const struct render_quality_setup *s, struct image *out)
{
	struct render_scene sc = s->scene;
	struct render_context *ctx = NULL;
	struct render_output ro;
	int ss = s->quality.supersample, w = sc.camera.width, h = sc.camera.height, err;

	sc.mask |= RENDER_MASK_COMPOSITE;
	sc.camera.width = w * ss;
	sc.camera.height = h * ss;
	err = render_prepare(&sc, &ctx);
	if (err)
		return err;
	/* the composite alone: the components are summed into it, not stored */
	err = render_output_init_composite(&ro, &sc);
	if (err)
		goto out_ctx;
	err = render_components(ctx, &ro);
	if (err)
		goto out_ro;
	err = image_init(out, w, h, 4);
	if (err)
		goto out_ro;
	/* box filter, colour premultiplied by coverage */
	for (int y = 0; y < h; y++)
		for (int x = 0; x < w; x++) {
			double sum[4] = { 0, 0, 0, 0 };
			float *o = image_at(out, x, y);

			for (int sy = 0; sy < ss; sy++)
				for (int sx = 0; sx < ss; sx++) {
					const float *p = image_at(&ro.composite, x * ss + sx, y * ss + sy);

					for (int c = 0; c < 3; c++)
						sum[c] += (double)p[c] * p[3];
					sum[3] += p[3];
				}
			for (int c = 0; c < 3; c++)
				o[c] = sum[3] > 0 ? (float)(sum[c] / sum[3]) : 0.0f;
			o[3] = (float)(sum[3] / (ss * ss));
		}
out_ro:
	render_output_free(&ro);
out_ctx:
	render_context_free(ctx);
	return err;
}

/* The pearl over black (colour × alpha) in XYZ, scaled by exposure. */
static void pixel_xyz(const float *p, double exposure, double xyz[3])
{
	double rgb[3];

	for (int c = 0; c < 3; c++)
		rgb[c] = exposure * p[c] * p[3];
	colour_srgb_linear_to_xyz(rgb, xyz);
}

double render_quality_exposure(const struct image *ref)
{
	double sum = 0, xyz[3];
	long n = 0;

	for (int y = 0; y < ref->height; y++)
		for (int x = 0; x < ref->width; x++) {
			const float *p = image_at(ref, x, y);

			if (!(p[3] > 0.5f))
				continue;
			pixel_xyz(p, 1.0, xyz);
			sum += xyz[1];
			n++;
		}
	return n > 0 && sum > 0 ? 0.5 * n / sum : 1.0;
}

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;

	return (x > y) - (x < y);
}

int render_quality_error(const struct image *img, const struct image *ref, double exposure,
			 struct render_quality_error *e)
{
	double white[3], *de;
	long n = 0;

	memset(e, 0, sizeof(*e));
	if (img->width != ref->width || img->height != ref->height || img->channels != 4 ||
	    ref->channels != 4)
		return -EINVAL;
	de = malloc(sizeof(double) * (size_t)ref->width * ref->height + sizeof(double));
	if (!de)
		return -ENOMEM;
	colour_d65_white_xyz(white);
	for (int y = 0; y < ref->height; y++)
		for (int x = 0; x < ref->width; x++) {
			const float *r = image_at(ref, x, y), *p = image_at(img, x, y);
			double xr[3], xp[3], lr[3], lp[3];

			if (!(r[3] > 0.5f))
				continue;
			pixel_xyz(r, exposure, xr);
			pixel_xyz(p, exposure, xp);
			colour_xyz_to_lab(xr, white, lr);
			colour_xyz_to_lab(xp, white, lp);
			de[n] = colour_delta_e2000(lr, lp);
			if (!isfinite(de[n]))
				de[n] = 100;
			e->mean += de[n];
			n++;
		}
	if (n > 0) {
		qsort(de, (size_t)n, sizeof(double), cmp_double);
		e->mean /= n;
		e->p95 = de[(long)ceil(0.95 * n) - 1];
	}
	e->pixels = (int)n;
	free(de);
	return 0;
}

double render_quality_pearl_px(const struct render_scene *scene)
{
	const struct render_camera *c = &scene->camera;

	if (c->kind == RENDER_CAMERA_PINHOLE) {
		double d2 = 0;

		for (int k = 0; k < 3; k++)
			d2 += pow(c->position_mm[k] - scene->pearl.position_mm[k], 2);
		return scene->pearl.diameter_mm * c->focal_length_mm / sqrt(d2) /
		       (c->sensor_width_mm / c->width);
	}
	return c->fill * (c->width < c->height ? c->width : c->height);
}

double render_quality_cost(const struct render_quality *q, const struct nacre *nacre,
			   const struct render_scene *scene)
{
	int periods = periods_of(q, nacre), wl = (int)floor(400.0 / q->wavelength_step_nm + 1e-9) + 1;
	int samples = q->interference == INTERFERENCE_PARTIAL ? q->disorder_samples : 1;
	double pixels = (double)scene->camera.width * scene->camera.height * q->supersample *
			q->supersample;
	int lights = scene->light_count > 0 ? scene->light_count : 1;
	double cost, pix = COST_PIXEL_S;

	cost = COST_TABLE_S * wl * q->table_angles * samples * periods;
	if (render_quality_uses_mc(q))
		cost += COST_MC_PATH_S * (double)q->mc_samples * 9 * mc_periods_of(periods);
	if (q->blur == BLUR_METHOD_LAYERED && q->blur_fitted)
		cost += COST_FIT_S;
	if (q->blur == BLUR_METHOD_MC)
		pix *= 1.5;
	else if (q->blur == BLUR_METHOD_OFF)
		pix *= 0.8;
	if (q->texture)
		pix *= 1.1;
	cost += pix * pixels * lights;
	if (q->coherent_tint)
		cost += 1e-4;
	return cost;
}

/* --- the search --- */

enum { K_WL, K_ANGLES, K_PERIODS, K_SAMPLES, K_INTERF, K_BLUR, K_TEXTURE, K_TINT, K_SS };

static const int knob_levels[RENDER_QUALITY_KNOBS] = { 4, 4, 4, 5, 3, 6, 2, 2, 3 };
static const char *const knob_names[RENDER_QUALITY_KNOBS] = {
	"wavelength step", "table angles", "periods", "disorder samples", "interference",
	"blur", "texture", "coherent tint", "supersample",
};
static const double wl_levels[] = { 20, 10, 5, 2 };
static const int angle_levels[] = { 12, 23, 46, 91 };
static const int period_div[] = { 8, 4, 2, 1 };
static const int sample_levels[] = { 8, 16, 32, 64, 128 };
static const int ss_levels[] = { 1, 2, 4 };

const char *render_quality_knob_name(int knob)
{
	return knob >= 0 && knob < RENDER_QUALITY_KNOBS ? knob_names[knob] : "?";
}

static int periods_level(const struct nacre *n, int level)
{
	int p = n->periods / period_div[level];

	return p < 1 ? 1 : p;
}

void render_quality_set_level(struct render_quality *q, int knob, int level,
			      const struct render_quality *ref, const struct nacre *nacre)
{
	switch (knob) {
	case K_WL:
		q->wavelength_step_nm = wl_levels[level];
		break;
	case K_ANGLES:
		q->table_angles = angle_levels[level];
		break;
	case K_PERIODS:
		q->periods = level == 3 ? 0 : periods_level(nacre, level);
		break;
	case K_SAMPLES:
		q->disorder_samples = sample_levels[level];
		break;
	case K_INTERF:
		q->interference = level == 0 ? INTERFERENCE_INCOHERENT :
				  level == 1 ? INTERFERENCE_COHERENT : INTERFERENCE_PARTIAL;
		break;
	case K_BLUR:
		q->blur_fitted = 0;
		if (level == 0) {
			q->blur = BLUR_METHOD_OFF;
		} else if (level <= 2) {
			q->blur = BLUR_METHOD_LAYERED;
			q->blur_fitted = 1;
			q->blur_layers = level == 1 ? 3 : 6;
			q->mc_samples = ref->mc_samples / 20 > 0 ? ref->mc_samples / 20 : 1;
		} else {
			q->blur = BLUR_METHOD_MC;
			q->mc_samples = level == 3 ? ref->mc_samples / 10 :
					level == 4 ? ref->mc_samples / 3 : ref->mc_samples;
			if (q->mc_samples < 1)
				q->mc_samples = 1;
		}
		break;
	case K_TEXTURE:
		q->texture = level;
		break;
	case K_TINT:
		q->coherent_tint = level;
		break;
	case K_SS:
		q->supersample = ss_levels[level];
		break;
	}
}

void render_quality_level_name(int knob, int level, const struct render_quality *ref,
			       const struct nacre *nacre, char *buf, size_t len)
{
	struct render_quality q;

	render_quality_default(&q);
	render_quality_set_level(&q, knob, level, ref, nacre);
	switch (knob) {
	case K_WL:
		snprintf(buf, len, "%g nm", q.wavelength_step_nm);
		break;
	case K_ANGLES:
		snprintf(buf, len, "%d", q.table_angles);
		break;
	case K_PERIODS:
		snprintf(buf, len, "%d", periods_of(&q, nacre));
		break;
	case K_SAMPLES:
		snprintf(buf, len, "%d", q.disorder_samples);
		break;
	case K_INTERF:
		snprintf(buf, len, "%s", interference_mode_name(q.interference));
		break;
	case K_BLUR:
		if (q.blur == BLUR_METHOD_OFF)
			snprintf(buf, len, "off");
		else if (q.blur == BLUR_METHOD_LAYERED)
			snprintf(buf, len, "layered %d fitted", q.blur_layers);
		else
			snprintf(buf, len, "mc %llu", (unsigned long long)q.mc_samples);
		break;
	case K_TEXTURE:
	case K_TINT:
		snprintf(buf, len, "%s", level ? "on" : "off");
		break;
	case K_SS:
		snprintf(buf, len, "%dx%d", q.supersample, q.supersample);
		break;
	default:
		snprintf(buf, len, "?");
	}
}

/* The scene with the image scaled so the pearl spans min(its size, max_px) pixels. */
static void scaled_scene(const struct render_scene *scene, double max_px, struct render_scene *p)
{
	double px = render_quality_pearl_px(scene), f = 1;

	*p = *scene;
	if (px > max_px)
		f = max_px / px;
	p->camera.width = (int)lround(scene->camera.width * f);
	p->camera.height = (int)lround(scene->camera.height * f);
	if (p->camera.width < 8)
		p->camera.width = 8;
	if (p->camera.height < 8)
		p->camera.height = 8;
}

static void proxy_scene(const struct render_scene *scene, struct render_scene *p)
{
	scaled_scene(scene, RENDER_QUALITY_PROXY_PX, p);
}

static int render_at(const struct render_quality *q, const struct nacre *nacre,
		     const struct render_scene *scene, const char *cache_dir, struct image *out)
{
	struct render_quality_setup *s = malloc(sizeof(*s));
	int err;

	if (!s)
		return -ENOMEM;
	err = render_quality_prepare(q, nacre, scene, cache_dir, s);
	if (!err) {
		err = render_quality_render(s, out);
		render_quality_setup_free(s);
	}
	free(s);
	return err;
}

static int compare_renders(const struct render_quality *q, const struct render_quality *ref,
			   const struct nacre *nacre, const struct render_scene *scene,
			   const char *cache_dir, struct render_quality_error *e)
{
	struct image a = { 0 }, b = { 0 };
	int err = render_at(ref, nacre, scene, cache_dir, &b);

	if (!err)
		err = render_at(q, nacre, scene, cache_dir, &a);
	if (!err)
		err = render_quality_error(&a, &b, render_quality_exposure(&b), e);
	image_free(&a);
	image_free(&b);
	return err;
}

int render_quality_measure(const struct render_quality *q, const struct render_quality *reference,
			   const struct nacre *nacre, const struct render_scene *scene,
			   const struct render_quality_ladder *ladder, const char *cache_dir,
			   struct render_quality_error *e)
{
	struct render_scene p = *scene;

	if (ladder) {
		p.camera.width = ladder->proxy_width;
		p.camera.height = ladder->proxy_height;
	}
	return compare_renders(q, reference, nacre, &p, cache_dir, e);
}

/* The configuration a ladder measurement starts from: the defaults with the reference's 4 × 4
 * supersampling, so that a knob's error is its own and not the pixel footprint's (the
 * supersample knob carries that): at 1 × 1 the Monte Carlo blur's noise shows at twice its
 * 4 × 4 p95 (10^4 paths, a 51 px pearl: 1.41 against 0.86), and texture and tint are what
 * the footprint averages. */
static void knob_base(int knob, struct render_quality *q)
{
	(void)knob;
	render_quality_default(q);
	q->supersample = 4;
}

int render_quality_ladder_measure(const struct nacre *nacre, const struct render_scene *scene,
				  const struct render_quality *reference, const char *cache_dir,
				  FILE *explain, struct render_quality_ladder *ld)
{
	struct render_scene proxy, vs;
	int err = 0;

	memset(ld, 0, sizeof(*ld));
	ld->reference = *reference;
	proxy_scene(scene, &proxy);
	scaled_scene(scene, RENDER_QUALITY_VERIFY_PX, &vs);
	ld->proxy_width = proxy.camera.width;
	ld->proxy_height = proxy.camera.height;
	ld->verify_width = vs.camera.width;
	ld->verify_height = vs.camera.height;
	ld->pearl_px = render_quality_pearl_px(scene);
	ld->proxy_pearl_px = render_quality_pearl_px(&proxy);
	if (explain)
		fprintf(explain, "tolerance search: the pearl spans %.0f px; knobs measured on a "
			"%dx%d proxy (pearl %.0f px), the footprint knobs (texture, tint, "
			"supersample) at %dx%d, each against its reference level with the "
			"others at the defaults, supersampled 4 x 4\n", ld->pearl_px, ld->proxy_width,
			ld->proxy_height, ld->proxy_pearl_px, ld->verify_width, ld->verify_height);
	for (int k = 0; k < RENDER_QUALITY_KNOBS && !err; k++) {
		struct render_quality top;
		struct image ref = { 0 };
		double exposure;
		int top_level = knob_levels[k] - 1;
		/* errors that depend on the pixel footprint are measured at the real one */
		const struct render_scene *at = k == K_TEXTURE || k == K_TINT || k == K_SS ? &vs :
										       &proxy;

		ld->levels[k] = knob_levels[k];
		knob_base(k, &top);
		render_quality_set_level(&top, k, top_level, reference, nacre);
		err = render_at(&top, nacre, at, cache_dir, &ref);
		if (err)
			break;
		exposure = render_quality_exposure(&ref);
		for (int l = 0; l < knob_levels[k] && !err; l++) {
			struct render_quality q;
			struct render_quality_error e = { 0 };
			struct image img = { 0 };
			char name[64];

			knob_base(k, &q);
			render_quality_set_level(&q, k, l, reference, nacre);
			if (l < top_level) {
				err = render_at(&q, nacre, at, cache_dir, &img);
				if (!err)
					err = render_quality_error(&img, &ref, exposure, &e);
				image_free(&img);
			}
			ld->level[k][l].mean = e.mean;
			ld->level[k][l].p95 = e.p95;
			ld->level[k][l].cost_s = render_quality_cost(&q, nacre, scene);
			if (explain) {
				render_quality_level_name(k, l, reference, nacre, name, sizeof(name));
				fprintf(explain, "  %-16s %-18s dE mean %6.3f p95 %6.3f  cost %8.3f s\n",
					l == 0 ? knob_names[k] : "", name, e.mean, e.p95,
					ld->level[k][l].cost_s);
			}
		}
		image_free(&ref);
	}
	return err;
}

void render_quality_of_levels(const struct render_quality_ladder *ld, const int *level,
			      const struct nacre *nacre, struct render_quality *q)
{
	render_quality_default(q);
	for (int k = 0; k < RENDER_QUALITY_KNOBS; k++)
		render_quality_set_level(q, k, level[k], &ld->reference, nacre);
}

/* The knobs' errors add in quadrature: √Σ_k e_k² for the mean and the p95 alike. */
void render_quality_predict(const struct render_quality_ladder *ld, const int *level,
			    double *mean, double *p95)
{
	*mean = *p95 = 0;
	for (int k = 0; k < RENDER_QUALITY_KNOBS; k++) {
		*mean += pow(ld->level[k][level[k]].mean, 2);
		*p95 += pow(ld->level[k][level[k]].p95, 2);
	}
	*mean = sqrt(*mean);
	*p95 = sqrt(*p95);
}

/* The cheapest combination of levels (render_quality_cost at the scene's size) whose predicted
 * mean and p95 are both within budget. Every one of the ∏ levels (at most 207,360)
 * combinations is tried: the cost is a product over the table knobs (wavelengths × angles ×
 * samples × periods), so the error budget must go wherever it buys the most, which no
 * per-knob rule sees. Ties in cost go to the smaller predicted p95; the reference levels
 * (error 0) always qualify. Returns the cost. */
static double cheapest_within(const struct render_quality_ladder *ld, double budget,
			      const struct nacre *nacre, const struct render_scene *scene,
			      int *best)
{
	double sq_mean[RENDER_QUALITY_KNOBS][RENDER_QUALITY_MAX_LEVELS];
	double sq_p95[RENDER_QUALITY_KNOBS][RENDER_QUALITY_MAX_LEVELS];
	double b2 = budget * budget, best_cost = INFINITY, best_p95 = INFINITY;
	int level[RENDER_QUALITY_KNOBS] = { 0 };

	for (int k = 0; k < RENDER_QUALITY_KNOBS; k++) {
		best[k] = ld->levels[k] - 1;
		for (int l = 0; l < ld->levels[k]; l++) {
			sq_mean[k][l] = ld->level[k][l].mean * ld->level[k][l].mean;
			sq_p95[k][l] = ld->level[k][l].p95 * ld->level[k][l].p95;
		}
	}
	for (;;) {
		double m = 0, p = 0;
		int k;

		for (k = 0; k < RENDER_QUALITY_KNOBS; k++) {
			m += sq_mean[k][level[k]];
			p += sq_p95[k][level[k]];
		}
		if (m <= b2 && p <= b2) {
			struct render_quality q;
			double cost;

			render_quality_of_levels(ld, level, nacre, &q);
			cost = render_quality_cost(&q, nacre, scene);
			if (cost < best_cost || (cost == best_cost && p < best_p95)) {
				best_cost = cost;
				best_p95 = p;
				memcpy(best, level, sizeof(level));
			}
		}
		for (k = 0; k < RENDER_QUALITY_KNOBS && ++level[k] == ld->levels[k]; k++)
			level[k] = 0;
		if (k == RENDER_QUALITY_KNOBS)
			break;
	}
	return best_cost;
}

/* Verification renders per pick, at most: the calibrated walk takes PICK_WALK of them, the
 * descent the rest. The descent moves only for a saving of at least 1 − PICK_MIN_SAVING
 * of the predicted cost: smaller differences are within the cost model's own error (the
 * chart's measured costs scatter by more around it), not worth the error they buy. */
#define PICK_RENDERS 16
#define PICK_WALK 6
#define PICK_MIN_SAVING 0.95

struct pick {
	const struct render_quality_ladder *ld;
	double tol;
	const struct nacre *nacre;
	const struct render_scene *scene, *verify; /* verify: where the renders are compared */
	const char *cache_dir;
	FILE *explain;
	const struct image *ref;
	double exposure;
	int tried[PICK_RENDERS][RENDER_QUALITY_KNOBS], n_tried;
	double best_cost;
	struct render_quality_choice *ch;
};

static int pick_seen(const struct pick *pk, const int *level)
{
	for (int i = 0; i < pk->n_tried; i++)
		if (!memcmp(pk->tried[i], level, sizeof(pk->tried[i])))
			return 1;
	return 0;
}

/* Render level at the verification size against the reference; keep it when it passes and
 * is the cheapest so far. *pass: whether mean and p95 are within the tolerance. */
static int pick_try(struct pick *pk, const int *level, const char *why, double *mean,
		    double *p95, struct render_quality_error *e, int *pass)
{
	struct render_quality q;
	struct image img = { 0 };
	double cost;
	int err;

	render_quality_predict(pk->ld, level, mean, p95);
	render_quality_of_levels(pk->ld, level, pk->nacre, &q);
	cost = render_quality_cost(&q, pk->nacre, pk->scene);
	memcpy(pk->tried[pk->n_tried++], level, sizeof(pk->tried[0]));
	err = render_at(&q, pk->nacre, pk->verify, pk->cache_dir, &img);
	if (!err)
		err = render_quality_error(&img, pk->ref, pk->exposure, e);
	image_free(&img);
	if (err)
		return err;
	*pass = e->mean <= pk->tol && e->p95 <= pk->tol;
	if (pk->explain)
		fprintf(pk->explain, "  %-26s predicted mean %.3f p95 %.3f, measured mean %.3f p95 "
			"%.3f (%s), cost %.3f s\n", why, *mean, *p95, e->mean, e->p95,
			*pass ? "within" : "over", cost);
	if (*pass && cost < pk->best_cost) {
		struct render_quality_choice *ch = pk->ch;

		pk->best_cost = cost;
		ch->met = 1;
		ch->quality = q;
		memcpy(ch->level, level, sizeof(ch->level));
		ch->predicted_mean = *mean;
		ch->predicted_p95 = *p95;
		ch->measured_mean = e->mean;
		ch->measured_p95 = e->p95;
		ch->steps = pk->n_tried - 1;
	}
	return 0;
}

struct neighbour {
	double cost;
	int knob;
};

static int by_cost(const void *a, const void *b)
{
	const struct neighbour *x = a, *y = b;

	if (x->cost != y->cost)
		return (x->cost > y->cost) - (x->cost < y->cost);
	return x->knob - y->knob;
}

int render_quality_pick(const struct render_quality_ladder *ld, double tol,
			const struct nacre *nacre, const struct render_scene *scene,
			const char *cache_dir, int verify, FILE *explain,
			struct render_quality_choice *ch)
{
	int level[RENDER_QUALITY_KNOBS], err = 0;
	struct render_scene vs;
	struct image ref = { 0 };
	struct pick pk = { .ld = ld, .tol = tol, .nacre = nacre, .scene = scene, .verify = &vs,
			   .cache_dir = cache_dir, .explain = explain, .ref = &ref, .exposure = 1,
			   .best_cost = INFINITY, .ch = ch };
	double budget = tol;

	if (!(tol > 0))
		return -EINVAL;
	memset(ch, 0, sizeof(*ch));
	ch->measured_mean = ch->measured_p95 = NAN;
	/* antialiasing is not a knob: on */
	scaled_scene(scene, RENDER_QUALITY_VERIFY_PX, &vs);
	if (!verify) {
		cheapest_within(ld, tol, nacre, scene, ch->level);
		render_quality_predict(ld, ch->level, &ch->predicted_mean, &ch->predicted_p95);
		render_quality_of_levels(ld, ch->level, nacre, &ch->quality);
		ch->met = 1;
		goto out;
	}
	err = render_at(&ld->reference, nacre, &vs, cache_dir, &ref);
	if (err)
		return err;
	pk.exposure = render_quality_exposure(&ref);
	/* 1. The calibrated walk: the cheapest combination predicted within the budget, rendered
	 * at the scene's own size (up to RENDER_QUALITY_VERIFY_PX) against the reference. The
	 * measured error recalibrates the prediction (taken to scale by measured/predicted, the
	 * root sum of squares being only a model): the next budget is
	 * 0.9 · tol · min(predicted/measured) over mean and p95 — smaller after a miss, larger
	 * after a pass with room to spare. It stops when the next combination would cost no less
	 * than the best that passed, or repeats itself. */
	if (explain)
		fprintf(explain, "tolerance %g: the cheapest combinations predicted within a "
			"budget, verified at %dx%d against the reference:\n", tol, vs.camera.width,
			vs.camera.height);
	while (pk.n_tried < PICK_WALK) {
		double cost = cheapest_within(ld, budget, nacre, scene, level), mean, p95, next;
		struct render_quality_error e;
		char why[40];
		int pass;

		if (pick_seen(&pk, level) || cost >= pk.best_cost)
			break;
		snprintf(why, sizeof(why), "budget %.3f:", budget);
		err = pick_try(&pk, level, why, &mean, &p95, &e, &pass);
		if (err)
			goto out;
		if (!(mean > 0 || p95 > 0))
			break; /* the reference itself */
		next = INFINITY;
		if (e.mean > 0)
			next = fmin(next, 0.9 * tol * mean / e.mean);
		if (e.p95 > 0)
			next = fmin(next, 0.9 * tol * p95 / e.p95);
		next = fmin(next, 4 * budget);
		if (!pass)
			next = fmin(next, 0.8 * budget);
		else if (next <= budget)
			break;
		budget = next;
	}
	/* 2. Greedy descent from the cheapest combination that passed: its neighbours one level
	 * down on one knob, cheapest first, are rendered in turn; the first that passes is taken
	 * and the descent goes on from it, until no neighbour passes or the renders run out. The
	 * ladder measures each knob with the others at their defaults, which overstates a knob
	 * whose error the finer levels of the others hide (Monte Carlo noise averaged out by
	 * supersampling), so the prediction alone leaves cost on the table. Levels that on their
	 * own are over 2 × tol are not tried, nor neighbours that save under 5 %. */
	while (ch->met && pk.n_tried < PICK_RENDERS) {
		struct neighbour nb[RENDER_QUALITY_KNOBS];
		int n = 0, moved = 0;

		for (int k = 0; k < RENDER_QUALITY_KNOBS; k++) {
			const struct render_quality_level *lv;
			struct render_quality q;

			if (ch->level[k] == 0)
				continue;
			lv = &ld->level[k][ch->level[k] - 1];
			if (lv->mean > 2 * tol || lv->p95 > 2 * tol)
				continue;
			memcpy(level, ch->level, sizeof(level));
			level[k]--;
			if (pick_seen(&pk, level))
				continue;
			render_quality_of_levels(ld, level, nacre, &q);
			nb[n].cost = render_quality_cost(&q, nacre, scene);
			nb[n].knob = k;
			if (nb[n].cost < PICK_MIN_SAVING * pk.best_cost)
				n++;
		}
		qsort(nb, (size_t)n, sizeof(nb[0]), by_cost);
		for (int i = 0; i < n && pk.n_tried < PICK_RENDERS && !moved; i++) {
			struct render_quality_error e;
			double mean, p95;
			char why[40];
			int pass;

			memcpy(level, ch->level, sizeof(level));
			level[nb[i].knob]--;
			snprintf(why, sizeof(why), "descent, %s down:", knob_names[nb[i].knob]);
			err = pick_try(&pk, level, why, &mean, &p95, &e, &pass);
			if (err)
				goto out;
			moved = pass;
		}
		if (!moved)
			break;
	}
	if (!ch->met) {
		/* the tolerance could not be met: the reference */
		ch->quality = ld->reference;
		for (int k = 0; k < RENDER_QUALITY_KNOBS; k++)
			ch->level[k] = ld->levels[k] - 1;
		ch->predicted_mean = ch->predicted_p95 = 0;
		ch->measured_mean = ch->measured_p95 = 0;
		ch->steps = pk.n_tried;
	}
out:
	ch->cost_s = render_quality_cost(&ch->quality, nacre, scene);
	if (!err && explain) {
		fprintf(explain, "chose for dE2000 <= %g (p95 and mean over the pearl's pixels):\n",
			tol);
		for (int k = 0; k < RENDER_QUALITY_KNOBS; k++) {
			char name[64];

			render_quality_level_name(k, ch->level[k], &ld->reference, nacre, name,
						  sizeof(name));
			fprintf(explain, "  %-16s %-18s (alone: dE mean %.3f p95 %.3f)\n",
				knob_names[k], name, ld->level[k][ch->level[k]].mean,
				ld->level[k][ch->level[k]].p95);
		}
		fprintf(explain, "  %-16s %-18s (not a knob: its cost is nil)\n", "antialias", "on");
		fprintf(explain, "  predicted mean %.3f p95 %.3f, measured mean %.3f p95 %.3f; "
			"cost %.3f s (reference %.3f s)%s\n", ch->predicted_mean, ch->predicted_p95,
			ch->measured_mean, ch->measured_p95, ch->cost_s,
			render_quality_cost(&ld->reference, nacre, scene),
			ch->met ? "" : "; the tolerance cannot be met: the reference");
	}
	image_free(&ref);
	return err;
}
