/* pearlrig brdf: the subsurface blur's BRDF by Monte Carlo or by the layered approximation,
 * as a slice in the plane of incidence or as the whole table. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "blur_layered.h"
#include "cli.h"
#include "commands.h"
#include "render.h"
#include "subsurface_mc.h"

static const char brdf_usage[] =
	"Usage: pearlrig brdf --method mc|layered --theta-in DEG [--samples N] [--seed N]\n"
	"                     [--periods N] [--sigma S] [--format csv|json] [--table FILE]\n"
	"                     [--cache-dir DIR | --no-cache]\n"
	"\n"
	"The subsurface blur of the nacre stack as a BRDF (1/sr) for light arriving at\n"
	"--theta-in degrees: by Monte Carlo path tracing through the layers (mc) or by the\n"
	"paper's layered Beckmann approximation (layered).\n"
	"\n"
	"Prints the slice in the plane of incidence: CSV theta_out_deg,brdf,stderr, the signed\n"
	"outgoing angle (positive on the mirror side), the BRDF and its standard error (0 for\n"
	"layered). --table FILE writes every bin: theta_in_deg,theta_out_deg,phi_out_deg,brdf,\n"
	"stderr (phi_out measured from the mirror direction).\n"
	"\n"
	"  --samples N   Monte Carlo paths (default 100000)\n"
	"  --seed N      Monte Carlo seed (default 1)\n"
	"  --periods N   nacre periods traced (default 10)\n"
	"  --sigma S     facet slope standard deviation (default 0.1; the layered model uses\n"
	"                the same surface, Beckmann m = sqrt(2) S)\n";

struct brdf_args {
	int layered, json, have_method, have_theta;
	double theta_in_deg, sigma;
	uint64_t samples, seed;
	int periods;
	const char *table_path;
	const char *cache_dir;
	char cache_buf[4096];
};

static int parse_brdf_args(int argc, char **argv, struct brdf_args *a)
{
	enum { O_METHOD = 256, O_THETA, O_SAMPLES, O_SEED, O_PERIODS, O_SIGMA, O_FORMAT, O_TABLE,
	       O_CACHE, O_NO_CACHE };
	static const struct option longopts[] = {
		{ "method", required_argument, NULL, O_METHOD },
		{ "theta-in", required_argument, NULL, O_THETA },
		{ "samples", required_argument, NULL, O_SAMPLES },
		{ "seed", required_argument, NULL, O_SEED },
		{ "periods", required_argument, NULL, O_PERIODS },
		{ "sigma", required_argument, NULL, O_SIGMA },
		{ "format", required_argument, NULL, O_FORMAT },
		{ "table", required_argument, NULL, O_TABLE },
		{ "cache-dir", required_argument, NULL, O_CACHE },
		{ "no-cache", no_argument, NULL, O_NO_CACHE },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	int c, bad = 0;

	memset(a, 0, sizeof(*a));
	a->samples = 100000;
	a->seed = 1;
	a->periods = 10;
	a->sigma = 0.1;
	a->cache_dir = cli_cache_dir(a->cache_buf, sizeof(a->cache_buf));
	optind = 1;
	while (!bad && (c = cli_getopt("brdf", argc, argv, ":h", longopts)) != -1) {
		switch (c) {
		case O_METHOD:
			a->have_method = 1;
			if (!strcmp(optarg, "mc") || !strcmp(optarg, "layered")) {
				a->layered = !strcmp(optarg, "layered");
			} else {
				cli_error("brdf", "--method: '%s' is not mc or layered", optarg);
				bad = 1;
			}
			break;
		case O_THETA:
			bad = cli_parse_double("brdf", "--theta-in", optarg, 0, 89.9,
					       &a->theta_in_deg);
			a->have_theta = 1;
			break;
		case O_SAMPLES:
			bad = cli_parse_u64("brdf", "--samples", optarg, &a->samples);
			if (!bad && (a->samples < 1 || a->samples > SUBSURFACE_MC_MAX_SAMPLES)) {
				cli_error("brdf", "--samples: %s is out of range [1, %llu]", optarg,
					  (unsigned long long)SUBSURFACE_MC_MAX_SAMPLES);
				bad = 1;
			}
			break;
		case O_SEED:
			bad = cli_parse_u64("brdf", "--seed", optarg, &a->seed);
			break;
		case O_PERIODS:
			bad = cli_parse_int("brdf", "--periods", optarg, 1, 100000, &a->periods);
			break;
		case O_SIGMA:
			bad = cli_parse_double("brdf", "--sigma", optarg, 0.001, 2.0, &a->sigma);
			break;
		case O_FORMAT:
			if (!strcmp(optarg, "csv") || !strcmp(optarg, "json")) {
				a->json = !strcmp(optarg, "json");
			} else {
				cli_error("brdf", "--format: '%s' is not csv or json", optarg);
				bad = 1;
			}
			break;
		case O_TABLE:
			a->table_path = optarg;
			break;
		case O_CACHE:
			a->cache_dir = optarg;
			break;
		case O_NO_CACHE:
			a->cache_dir = NULL;
			break;
		case 'h':
			fputs(brdf_usage, stdout);
			return 1;
		default:
			bad = 1;
		}
	}
	if (bad)
		return -EINVAL;
	if (cli_reject_positional("brdf", argc, argv))
		return -EINVAL;
	if (!a->have_method || !a->have_theta) {
		cli_error("brdf", "%s is required (see --help)",
			  !a->have_method ? "--method mc|layered" : "--theta-in DEG");
		return -EINVAL;
	}
	return 0;
}

/* The table the command reports: Monte Carlo traced, or the layered model binned alike. */
static int make_table(const struct brdf_args *a, struct subsurface_mc_table *t)
{
	struct subsurface_mc_params p;
	enum subsurface_mc_source source;
	int ret, store_error;

	subsurface_mc_params_default(&p);
	p.nacre.periods = a->periods > p.nacre.periods ? a->periods : p.nacre.periods;
	p.periods = a->periods;
	p.sigma = a->sigma;
	p.theta_in_count = 1;
	p.theta_in_deg[0] = a->theta_in_deg;
	p.samples = a->samples;
	p.seed = a->seed;
	if (!a->layered)
		return subsurface_mc_table_get(&p, a->cache_dir, t, &source, &store_error);

	/* the layered approximation on the same bins, for the same surface */
	{
		struct render_scene scene;
		struct blur_layered_params lp;
		size_t cells = (size_t)p.theta_out_bins * p.phi_out_bins;

		render_scene_default(&scene);
		blur_layered_from_render(&scene.blur, M_SQRT2 * a->sigma, &lp);
		memset(t, 0, sizeof(*t));
		t->params = p;
		t->brdf = malloc(sizeof(double) * cells);
		t->brdf_stderr = calloc(cells, sizeof(double));
		t->energy = calloc(1, sizeof(*t->energy));
		if (!t->brdf || !t->brdf_stderr || !t->energy) {
			subsurface_mc_table_free(t);
			return -ENOMEM;
		}
		ret = blur_layered_fill_table(&lp, &p, 4, t->brdf);
		if (ret)
			subsurface_mc_table_free(t);
		return ret;
	}
}

/* Signed in-plane slice: the back half (φ = 180°) at −θ_out, the mirror half (φ = 0) at +θ_out. */
static int slice(const struct subsurface_mc_table *t, double *angle, double *value, double *err)
{
	const struct subsurface_mc_params *p = &t->params;
	int n = 0;

	for (int j = p->theta_out_bins - 1; j >= 0; j--, n++) {
		int cell = subsurface_mc_cell(p, 0, j, p->phi_out_bins - 1);

		angle[n] = -subsurface_mc_theta_out_deg(p, j);
		value[n] = t->brdf[cell];
		err[n] = t->brdf_stderr[cell];
	}
	for (int j = 0; j < p->theta_out_bins; j++, n++) {
		int cell = subsurface_mc_cell(p, 0, j, 0);

		angle[n] = subsurface_mc_theta_out_deg(p, j);
		value[n] = t->brdf[cell];
		err[n] = t->brdf_stderr[cell];
	}
	return n;
}

static int write_table(const struct subsurface_mc_table *t, const char *path)
{
	const struct subsurface_mc_params *p = &t->params;
	FILE *f = fopen(path, "w");

	if (!f) {
		cli_error("brdf", "--table %s: %s", path, strerror(errno));
		return -errno;
	}
	fprintf(f, "theta_in_deg,theta_out_deg,phi_out_deg,brdf,stderr\n");
	for (int a = 0; a < p->theta_in_count; a++)
		for (int j = 0; j < p->theta_out_bins; j++)
			for (int k = 0; k < p->phi_out_bins; k++) {
				int cell = subsurface_mc_cell(p, a, j, k);

				fprintf(f, "%.15g,%.15g,%.15g,%.15g,%.15g\n", p->theta_in_deg[a],
					subsurface_mc_theta_out_deg(p, j),
					subsurface_mc_phi_out_deg(p, k), t->brdf[cell],
					t->brdf_stderr[cell]);
			}
	if (fclose(f) != 0) {
		cli_error("brdf", "--table %s: write failed", path);
		return -EIO;
	}
	return 0;
}

int cmd_brdf(int argc, char **argv)
{
	struct brdf_args a;
	struct subsurface_mc_table t;
	double *angle, *value, *err;
	int ret, n, status = PEARLRIG_EXIT_INTERNAL;

	ret = parse_brdf_args(argc, argv, &a);
	if (ret)
		return ret > 0 ? PEARLRIG_EXIT_OK : PEARLRIG_EXIT_BAD_INPUT;
	ret = make_table(&a, &t);
	if (ret) {
		cli_error("brdf", "cannot compute the table: %s", strerror(-ret));
		return ret == -EINVAL ? PEARLRIG_EXIT_BAD_INPUT : PEARLRIG_EXIT_INTERNAL;
	}
	angle = malloc(sizeof(double) * 2 * t.params.theta_out_bins);
	value = malloc(sizeof(double) * 2 * t.params.theta_out_bins);
	err = malloc(sizeof(double) * 2 * t.params.theta_out_bins);
	if (!angle || !value || !err)
		goto out_free;
	n = slice(&t, angle, value, err);
	/* the table first: a path that cannot be written fails before anything is printed */
	if (a.table_path && write_table(&t, a.table_path)) {
		status = PEARLRIG_EXIT_FAILED;
		goto out_free;
	}
	if (a.json) {
		printf("{\"method\":\"%s\",\"theta_in_deg\":%.15g,\"theta_out_deg\":",
		       a.layered ? "layered" : "mc", a.theta_in_deg);
		cli_print_json_array(angle, n);
		printf(",\"brdf\":");
		cli_print_json_array(value, n);
		printf(",\"stderr\":");
		cli_print_json_array(err, n);
		if (!a.layered)
			printf(",\"reflected\":%.15g,\"reflected_stderr\":%.15g,\"nucleus\":%.15g",
			       t.energy[0].reflected, t.energy[0].reflected_stderr,
			       t.energy[0].nucleus);
		printf("}\n");
	} else {
		printf("theta_out_deg,brdf,stderr\n");
		for (int i = 0; i < n; i++)
			printf("%.15g,%.15g,%.15g\n", angle[i], value[i], err[i]);
	}
	status = PEARLRIG_EXIT_OK;
	if (fflush(stdout) != 0)
		status = PEARLRIG_EXIT_FAILED;
out_free:
	free(angle);
	free(value);
	free(err);
	subsurface_mc_table_free(&t);
	return status;
}
