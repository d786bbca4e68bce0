/* The fitter's options: their defaults, and each set by its name from text (a rig config's
 * [grading] keys, bench_grade's BENCH_GRADE_FIT), with the range each may take. */
#include "pearl_fit.h"
#include "pearl_fit_private.h"

#include <errno.h>
#include <math.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

void pearl_fit_options_default(struct pearl_fit_options *opt)
{
	memset(opt, 0, sizeof(*opt));
	opt->downsample = 2;
	opt->max_evaluations = 60;
	opt->roughness_gauss_newton = true;
	opt->starts = 2;
	opt->residual_limit = 4;
	opt->identifiable_rel = 0.25;
	opt->saturated_limit = 0.6;
	opt->focus_limit = 0.85;
	opt->shape_tilt_limit_rad = 0.02;
	opt->model_error_rel = 0.02;
	opt->grain_kappa = GRAIN_KAPPA;
	opt->grain_kappa_sd = GRAIN_KAPPA_SD;
	opt->grain_kappa_jpeg_gain = GRAIN_KAPPA_JPEG_GAIN;
	opt->grain_kappa_jpeg_onset = GRAIN_KAPPA_JPEG_ONSET;
	opt->ln_roughness_model_sd = LN_ROUGHNESS_MODEL_SD;
	opt->diameter_model_sd_mm = DIAMETER_MODEL_SD_MM;
	opt->diameter_model_sd_off_round_mm = DIAMETER_MODEL_SD_OFF_ROUND_MM;
	opt->aragonite_model_sd_nm = ARAGONITE_MODEL_SD_NM;
	opt->aragonite_model_sd_jpeg_nm = ARAGONITE_MODEL_SD_JPEG_NM;
	opt->grain_full_res = false;
	opt->full_res_min_broadening = 0.05;
	opt->drop_min_asymmetry = 0.0004;
	opt->end_on_drop_max_roundness = 0.998;
	opt->end_on_drop_max_irregularity = 0.0025;
	opt->free_highlight = false;
	opt->refine_geometry = true;
	opt->fit_lean = true;
	opt->grain_normals = true;
	opt->zone_deg = 60;
	opt->blemish_min_area_mm2 = 10;
}

/* κ_JPEG² = κ² + gain (s − onset)⁺: the grain broadening the compression adds grows with its
 * steps (docs/model.md, "JPEG and the grain"); the spread keeps its share of κ */
void pearl_fit_grain_kappa(const struct pearl_fit_options *opt, double luma_scale, double *kappa,
			   double *kappa_sd)
{
	double k = opt->grain_kappa, extra = 0;

	if (luma_scale > 0)
		extra = opt->grain_kappa_jpeg_gain * fmax(0, luma_scale - opt->grain_kappa_jpeg_onset);
	*kappa = sqrt(k * k + extra);
	*kappa_sd = k > 0 ? opt->grain_kappa_sd * *kappa / k : opt->grain_kappa_sd;
}

enum option_kind { OPT_INT, OPT_DOUBLE, OPT_BOOL };

struct option_key {
	const char *name;
	enum option_kind kind;
	size_t offset;
	double min, max;
};

#define OPT(name, kind, min, max) \
	{ #name, kind, offsetof(struct pearl_fit_options, name), min, max }

/* Every option a rig may set (the meanings: pearl_fit.h). */
static const struct option_key option_keys[] = {
	OPT(downsample, OPT_INT, 1, 16),
	OPT(max_evaluations, OPT_INT, 1, 100000),
	OPT(roughness_gauss_newton, OPT_BOOL, 0, 1),
	OPT(starts, OPT_INT, 1, 64),
	OPT(residual_limit, OPT_DOUBLE, 0.01, 1e9),
	OPT(identifiable_rel, OPT_DOUBLE, 1e-3, 1e3),
	OPT(saturated_limit, OPT_DOUBLE, 0, 1),
	OPT(focus_limit, OPT_DOUBLE, 0, 10),
	OPT(free_highlight, OPT_BOOL, 0, 1),
	OPT(refine_geometry, OPT_BOOL, 0, 1),
	OPT(fit_lean, OPT_BOOL, 0, 1),
	OPT(grain_normals, OPT_BOOL, 0, 1),
	OPT(zone_deg, OPT_DOUBLE, 1, 89),
	OPT(blemish_min_area_mm2, OPT_DOUBLE, 0, 1e4),
	OPT(shape_tilt_limit_rad, OPT_DOUBLE, 0, 1),
	OPT(model_error_rel, OPT_DOUBLE, 0, 1),
	OPT(grain_kappa, OPT_DOUBLE, 0, 10),
	OPT(grain_kappa_sd, OPT_DOUBLE, 0, 10),
	OPT(grain_kappa_jpeg_gain, OPT_DOUBLE, 0, 100),
	OPT(grain_kappa_jpeg_onset, OPT_DOUBLE, 0, 100),
	OPT(ln_roughness_model_sd, OPT_DOUBLE, 0, 1),
	OPT(diameter_model_sd_mm, OPT_DOUBLE, 0, 10),
	OPT(diameter_model_sd_off_round_mm, OPT_DOUBLE, 0, 10),
	OPT(aragonite_model_sd_nm, OPT_DOUBLE, 0, 100),
	OPT(aragonite_model_sd_jpeg_nm, OPT_DOUBLE, 0, 100),
	OPT(grain_full_res, OPT_BOOL, 0, 1),
	OPT(full_res_min_broadening, OPT_DOUBLE, 0, 1e9),
	OPT(drop_min_asymmetry, OPT_DOUBLE, 0, 1),
	OPT(end_on_drop_max_roundness, OPT_DOUBLE, 0, 1),
	OPT(end_on_drop_max_irregularity, OPT_DOUBLE, 0, 1),
};

#define OPTION_COUNT (sizeof(option_keys) / sizeof(option_keys[0]))

const char *pearl_fit_option_name(int i)
{
	return i >= 0 && i < (int)OPTION_COUNT ? option_keys[i].name : NULL;
}

int pearl_fit_option_set(struct pearl_fit_options *opt, const char *name, const char *value,
			 char *err, size_t err_len)
{
	const struct option_key *k = NULL;
	char *end;
	double v;

	for (size_t i = 0; i < OPTION_COUNT; i++)
		if (!strcasecmp(option_keys[i].name, name))
			k = &option_keys[i];
	if (!k) {
		snprintf(err, err_len, "unknown fit option '%s'", name);
		return -ENOENT;
	}
	errno = 0;
	v = strtod(value, &end);
	if (end == value || *end || errno || !isfinite(v) ||
	    (k->kind != OPT_DOUBLE && v != floor(v))) {
		snprintf(err, err_len, "%s = '%s' is not %s", name, value,
			 k->kind == OPT_BOOL ? "0 or 1" : k->kind == OPT_INT ? "a whole number" :
			 "a number");
		return -EINVAL;
	}
	if (v < k->min || v > k->max) {
		snprintf(err, err_len, "%s = %s is outside [%g, %g]", name, value, k->min, k->max);
		return -EINVAL;
	}
	switch (k->kind) {
	case OPT_INT:
		*(int *)(void *)((char *)opt + k->offset) = (int)v;
		break;
	case OPT_DOUBLE:
		*(double *)(void *)((char *)opt + k->offset) = v;
		break;
	case OPT_BOOL:
		*(bool *)(void *)((char *)opt + k->offset) = v != 0;
		break;
	}
	return 0;
}

int pearl_fit_options_parse(struct pearl_fit_options *opt, const char *list, char *err,
			    size_t err_len)
{
	char buf[1024], *save = NULL;

	if (strlen(list) >= sizeof(buf)) {
		snprintf(err, err_len, "fit options too long");
		return -EINVAL;
	}
	strcpy(buf, list);
	for (char *item = strtok_r(buf, ", ", &save); item; item = strtok_r(NULL, ", ", &save)) {
		char *eq = strchr(item, '=');
		int ret;

		if (!eq) {
			snprintf(err, err_len, "'%s' is not NAME=VALUE", item);
			return -EINVAL;
		}
		*eq = '\0';
		ret = pearl_fit_option_set(opt, item, eq + 1, err, err_len);
		if (ret)
			return ret == -ENOENT ? -EINVAL : ret;
	}
	return 0;
}
