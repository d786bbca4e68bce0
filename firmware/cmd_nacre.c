/* pearlrig nacre: a nacre's reflectance spectrum and colour, and its two rendering tables
 * (built, or loaded from the cache). */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "cli.h"
#include "colour.h"
#include "colour_report.h"
#include "commands.h"
#include "nacre.h"

static const char nacre_usage[] =
	"Usage: pearlrig nacre [--aragonite-nm N] [--aragonite-jitter-nm N] [--aragonite-index N]\n"
	"                      [--organic-nm N] [--organic-jitter-nm N] [--organic-index N]\n"
	"                      [--periods N] [--nucleus-index N] [--samples N] [--seed N]\n"
	"                      [--angles N] [--illuminant NAME] [--cache-dir DIR | --no-cache]\n"
	"                      [--format text|json]\n"
	"\n"
	"Builds (or loads from the cache) the nacre's luminous-body and highlight tables and\n"
	"prints its reflectance spectrum at normal incidence with its colour, and the colour of\n"
	"both tables across angles. Defaults: an Akoya-like nacre (docs/model.md).\n"
	"\n"
	"  --samples N      disorder realisations averaged per table row (default 32)\n"
	"  --angles N       table rows from 0 to 90 degrees (default 46)\n"
	"  --cache-dir DIR  table cache (default $PEARLRIG_CACHE_DIR, $XDG_CACHE_HOME/pearlrig\n"
	"                   or ~/.cache/pearlrig); --no-cache always builds\n"
	"  --illuminant     E, D65 (default), A, LED-B3 or LED-B5\n";

struct nacre_args {
	struct nacre nacre;
	struct nacre_table_spec spec;
	struct illuminant light;
	const char *cache_dir;
	char cache_buf[4096];
	int json;
};

static int parse_nacre_args(int argc, char **argv, struct nacre_args *a)
{
	enum { O_ARAG_NM = 256, O_ARAG_JIT, O_ARAG_N, O_ORG_NM, O_ORG_JIT, O_ORG_N, O_PERIODS,
	       O_NUCLEUS, O_SAMPLES, O_SEED, O_ANGLES, O_ILLUM, O_CACHE, O_NO_CACHE, O_FORMAT };
	static const struct option longopts[] = {
		{ "aragonite-nm", required_argument, NULL, O_ARAG_NM },
		{ "aragonite-jitter-nm", required_argument, NULL, O_ARAG_JIT },
		{ "aragonite-index", required_argument, NULL, O_ARAG_N },
		{ "organic-nm", required_argument, NULL, O_ORG_NM },
		{ "organic-jitter-nm", required_argument, NULL, O_ORG_JIT },
		{ "organic-index", required_argument, NULL, O_ORG_N },
		{ "periods", required_argument, NULL, O_PERIODS },
		{ "nucleus-index", required_argument, NULL, O_NUCLEUS },
		{ "samples", required_argument, NULL, O_SAMPLES },
		{ "seed", required_argument, NULL, O_SEED },
		{ "angles", required_argument, NULL, O_ANGLES },
		{ "illuminant", required_argument, NULL, O_ILLUM },
		{ "cache-dir", required_argument, NULL, O_CACHE },
		{ "no-cache", no_argument, NULL, O_NO_CACHE },
		{ "format", required_argument, NULL, O_FORMAT },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	struct nacre *n = &a->nacre;
	char err[128];
	int c, bad = 0;

	memset(a, 0, sizeof(*a));
	nacre_default(n);
	nacre_table_spec_default(&a->spec);
	illuminant_from_name(&a->light, "D65");
	a->cache_dir = cli_cache_dir(a->cache_buf, sizeof(a->cache_buf));

	optind = 1;
	while (!bad && (c = cli_getopt("nacre", argc, argv, ":h", longopts)) != -1) {
		switch (c) {
		case O_ARAG_NM:
			bad = cli_parse_double("nacre", "--aragonite-nm", optarg, 1, 5000,
					       &n->aragonite_nm);
			break;
		case O_ARAG_JIT:
			bad = cli_parse_double("nacre", "--aragonite-jitter-nm", optarg, 0, 5000,
					       &n->aragonite_jitter_nm);
			break;
		case O_ARAG_N:
			bad = cli_parse_double("nacre", "--aragonite-index", optarg, 1, 3,
					       &n->aragonite_index);
			break;
		case O_ORG_NM:
			bad = cli_parse_double("nacre", "--organic-nm", optarg, 0, 1000,
					       &n->organic_nm);
			break;
		case O_ORG_JIT:
			bad = cli_parse_double("nacre", "--organic-jitter-nm", optarg, 0, 1000,
					       &n->organic_jitter_nm);
			break;
		case O_ORG_N:
			bad = cli_parse_double("nacre", "--organic-index", optarg, 1, 3,
					       &n->organic_index);
			break;
		case O_PERIODS:
			bad = cli_parse_int("nacre", "--periods", optarg, 1, 100000, &n->periods);
			break;
		case O_NUCLEUS:
			bad = cli_parse_double("nacre", "--nucleus-index", optarg, 1, 3,
					       &n->nucleus_index);
			break;
		case O_SAMPLES:
			bad = cli_parse_int("nacre", "--samples", optarg, 1, 100000, &a->spec.samples);
			break;
		case O_SEED:
			bad = cli_parse_u64("nacre", "--seed", optarg, &a->spec.seed);
			break;
		case O_ANGLES:
			bad = cli_parse_int("nacre", "--angles", optarg, 2, 1801, &a->spec.angle_count);
			break;
		case O_ILLUM:
			bad = illuminant_from_name(&a->light, optarg);
			if (bad)
				cli_error("nacre", "--illuminant: '%s' is not E, D65, A, LED-B3 or LED-B5",
					  optarg);
			break;
		case O_CACHE:
			a->cache_dir = optarg;
			break;
		case O_NO_CACHE:
			a->cache_dir = NULL;
			break;
		case O_FORMAT:
			if (!strcmp(optarg, "text") || !strcmp(optarg, "json")) {
				a->json = !strcmp(optarg, "json");
			} else {
				cli_error("nacre", "--format: '%s' is not text or json", optarg);
				bad = 1;
			}
			break;
		case 'h':
			fputs(nacre_usage, stdout);
			return 1;
		default:
			bad = 1;
		}
	}
	if (bad)
		return -EINVAL;
	if (cli_reject_positional("nacre", argc, argv))
		return -EINVAL;
	if (nacre_validate(n, err, sizeof(err))) {
		cli_error("nacre", "%s", err);
		return -EINVAL;
	}
	return 0;
}

static double seconds_since(const struct timespec *t0)
{
	struct timespec t1;

	clock_gettime(CLOCK_MONOTONIC, &t1);
	return (t1.tv_sec - t0->tv_sec) + 1e-9 * (t1.tv_nsec - t0->tv_nsec);
}

static const char *source_name(enum nacre_tables_source s)
{
	return s == NACRE_TABLES_LOADED ? "loaded" : s == NACRE_TABLES_REBUILT ? "rebuilt" :
									 "built";
}

/* Print table rows as colour, every `every` degrees. */
static void print_table_colours(const char *title, const struct nacre_tables *t,
				const double *xyz, int json)
{
	const struct nacre_table_spec *s = &t->spec;

	if (json)
		printf("\"%s\":[", title);
	else
		printf("%s\n", title);
	for (int a = 0, first = 1; a < s->angle_count; a++) {
		struct colour_report r;
		double deg = nacre_table_angle_deg(s, a);
		char hex[8];

		colour_report_from_xyz(xyz + 3 * a, &r);
		if (json) {
			printf("%s{\"angle_deg\":%.15g,\"srgb\":", first ? "" : ",", deg);
			cli_print_json_array(r.srgb, 3);
			printf(",\"Y\":%.15g}", r.xyz[1]);
			first = 0;
			continue;
		}
		if (fmod(deg + 1e-9, 15.0) > 1e-6 && a != s->angle_count - 1)
			continue;
		colour_report_hex(&r, hex);
		printf("  %5.1f deg  Y %.4f  xy (%.4f, %.4f)  sRGB %s\n", deg, r.xyz[1], r.xy[0],
		       r.xy[1], hex);
	}
	if (json)
		printf("]");
}

static void print_text(const struct nacre_args *a, const struct nacre_tables *t,
		       const struct colour_report *normal, const double *body_xyz,
		       const double *highlight_xyz)
{
	const struct nacre *n = &a->nacre;
	const struct wavelength_grid *g = &t->spec.grid;
	char hex[8];

	printf("Nacre: %d periods of aragonite %.0f ± %.0f nm (n %.3f) and organic %.0f ± %.0f nm "
	       "(n %.3f), on a nucleus of n %.3f\n\n",
	       n->periods, n->aragonite_nm, n->aragonite_jitter_nm, n->aragonite_index,
	       n->organic_nm, n->organic_jitter_nm, n->organic_index, n->nucleus_index);
	printf("Reflectance at normal incidence (unpolarised, partially coherent, mean of %d "
	       "disorder samples):\n", t->spec.samples);
	for (int i = 0; i < g->count; i++) {
		double lambda = wavelength_grid_nm(g, i);
		double R = t->highlight[i];
		int bar = (int)lround(60.0 * R);

		if (fmod(lambda - g->start_nm + 1e-9, 10.0) > 1e-6)
			continue;
		printf("  %5.0f nm  %.4f  %.*s\n", lambda, R, bar > 60 ? 60 : bar,
		       "############################################################");
	}
	colour_report_hex(normal, hex);
	printf("\nColour under %s: XYZ (%.4f, %.4f, %.4f)  xy (%.4f, %.4f)  sRGB %s  "
	       "L*a*b* (%.1f, %.1f, %.1f)\n\n",
	       illuminant_name(&a->light), normal->xyz[0], normal->xyz[1], normal->xyz[2],
	       normal->xy[0], normal->xy[1], hex, normal->lab[0], normal->lab[1], normal->lab[2]);
	print_table_colours("Luminous-body interference by view angle (the hue rings):", t,
			    body_xyz, 0);
	print_table_colours("Highlight tint by incidence angle:", t, highlight_xyz, 0);
}

int cmd_nacre(int argc, char **argv)
{
	struct nacre_args a;
	struct nacre_tables t;
	struct colour_weights weights;
	struct colour_report normal;
	enum nacre_tables_source source;
	struct timespec t0;
	double *body_xyz = NULL, *highlight_xyz = NULL, seconds;
	int ret, store_error, status = PEARLRIG_EXIT_INTERNAL;

	ret = parse_nacre_args(argc, argv, &a);
	if (ret)
		return ret > 0 ? PEARLRIG_EXIT_OK : PEARLRIG_EXIT_BAD_INPUT;

	clock_gettime(CLOCK_MONOTONIC, &t0);
	ret = nacre_tables_get(&a.nacre, &a.spec, a.cache_dir, &t, &source, &store_error);
	seconds = seconds_since(&t0);
	if (ret) {
		cli_error("nacre", "cannot build the nacre tables: %s", strerror(-ret));
		return ret == -EINVAL ? PEARLRIG_EXIT_BAD_INPUT : PEARLRIG_EXIT_INTERNAL;
	}
	fprintf(stderr, "pearlrig nacre: tables (%d angles x %d wavelengths) %s in %.3f s%s%s\n",
		a.spec.angle_count, a.spec.grid.count, source_name(source), seconds,
		a.cache_dir ? ", cache " : "", a.cache_dir ? a.cache_dir : "");
	if (store_error)
		cli_error("nacre", "warning: could not write the table cache in %s: %s",
			  a.cache_dir, strerror(-store_error));

	body_xyz = malloc(sizeof(double) * 3 * a.spec.angle_count);
	highlight_xyz = malloc(sizeof(double) * 3 * a.spec.angle_count);
	if (!body_xyz || !highlight_xyz || colour_weights_init(&weights, &a.spec.grid, &a.light))
		goto out_free;
	nacre_table_to_xyz(&t, t.body, &weights, body_xyz);
	nacre_table_to_xyz(&t, t.highlight, &weights, highlight_xyz);
	colour_report_from_xyz(highlight_xyz, &normal);

	if (a.json) {
		double *lambda = malloc(sizeof(double) * a.spec.grid.count);

		if (!lambda)
			goto out_free_weights;
		for (int i = 0; i < a.spec.grid.count; i++)
			lambda[i] = wavelength_grid_nm(&a.spec.grid, i);
		printf("{\"tables\":\"%s\",\"seconds\":%.6f,\"lambda_nm\":", source_name(source),
		       seconds);
		cli_print_json_array(lambda, a.spec.grid.count);
		printf(",\"R\":");
		cli_print_json_array(t.highlight, a.spec.grid.count);
		printf(",\"color\":");
		colour_report_print_json(&normal, illuminant_name(&a.light));
		printf(",");
		print_table_colours("body", &t, body_xyz, 1);
		printf(",");
		print_table_colours("highlight", &t, highlight_xyz, 1);
		printf("}\n");
		free(lambda);
	} else {
		print_text(&a, &t, &normal, body_xyz, highlight_xyz);
	}
	status = fflush(stdout) == 0 ? PEARLRIG_EXIT_OK : PEARLRIG_EXIT_FAILED;
out_free_weights:
	colour_weights_free(&weights);
out_free:
	free(body_xyz);
	free(highlight_xyz);
	nacre_tables_free(&t);
	return status;
}
