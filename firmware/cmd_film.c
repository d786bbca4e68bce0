/* pearlrig film: R and T spectra of a stack file, and the reflected colour. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli.h"
#include "colour.h"
#include "colour_report.h"
#include "commands.h"
#include "film.h"

#define STACK_FILE_MAX_BYTES (16u << 20)

static const char film_usage[] =
	"Usage: pearlrig film --stack FILE --theta DEG [--pol s|p|u] [--lambda START:STOP:STEP]\n"
	"                     [--mode coherent|incoherent|partial] [--jitter NM] [--samples N]\n"
	"                     [--seed N] [--illuminant E|D65|A|LED-B3|LED-B5] [--format csv|json]\n"
	"\n"
	"Reflectance R and transmittance T of a planar multilayer, one row per wavelength.\n"
	"\n"
	"  --stack FILE     the stack: ambient, layer, repeat N ... end, substrate (see README)\n"
	"  --theta DEG      incidence angle in the ambient medium, 0..90\n"
	"  --pol            s, p or u (unpolarised, the mean of s and p; default)\n"
	"  --lambda         wavelengths in nm, inclusive (default 380:780:5)\n"
	"  --mode           coherent (default), incoherent (intensities add), or partial\n"
	"                   (coherent, averaged over random layer thicknesses)\n"
	"  --jitter NM      partial: thickness standard deviation of every layer (default 0)\n"
	"  --samples N      partial: disorder realisations averaged (default 64)\n"
	"  --seed N         partial: random seed (default 1)\n"
	"  --illuminant     light for the colour in JSON output (default D65)\n"
	"  --format         csv (lambda_nm,R,T; default) or json (with the colour)\n";

struct film_args {
	const char *stack_path;
	double theta_deg;
	int have_theta;
	struct wavelength_grid grid;
	struct film_options opt;
	struct illuminant light;
	const char *illuminant_name;
	int json;
};

static int parse_lambda(const char *text, struct wavelength_grid *grid)
{
	double v[3];
	char *end;
	const char *p = text;

	for (int i = 0; i < 3; i++) {
		errno = 0;
		v[i] = strtod(p, &end);
		if (end == p || errno || !isfinite(v[i]) || *end != (i < 2 ? ':' : '\0'))
			goto out_bad;
		p = end + 1;
	}
	if (v[0] < 100.0 || v[1] > 5000.0 || wavelength_grid_init(grid, v[0], v[1], v[2]) ||
	    grid->count > 100000)
		goto out_bad;
	return 0;
out_bad:
	cli_error("film", "--lambda: '%s' is not START:STOP:STEP in nm with 100 <= START <= "
		  "STOP <= 5000 and STEP > 0", text);
	return -EINVAL;
}

static int parse_film_args(int argc, char **argv, struct film_args *a)
{
	static const struct option longopts[] = {
		{ "stack", required_argument, NULL, 'S' },
		{ "theta", required_argument, NULL, 't' },
		{ "pol", required_argument, NULL, 'p' },
		{ "lambda", required_argument, NULL, 'l' },
		{ "mode", required_argument, NULL, 'm' },
		{ "jitter", required_argument, NULL, 'j' },
		{ "samples", required_argument, NULL, 'n' },
		{ "seed", required_argument, NULL, 's' },
		{ "illuminant", required_argument, NULL, 'i' },
		{ "format", required_argument, NULL, 'f' },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	int c;

	memset(a, 0, sizeof(*a));
	wavelength_grid_init(&a->grid, 380.0, 780.0, 5.0);
	a->opt = (struct film_options){ FILM_COHERENT, FILM_POL_UNPOLARISED, 0.0, 64, 1 };
	illuminant_from_name(&a->light, "D65");
	a->illuminant_name = "D65";

	optind = 1;
	while ((c = cli_getopt("film", argc, argv, ":h", longopts)) != -1) {
		switch (c) {
		case 'S':
			a->stack_path = optarg;
			break;
		case 't':
			if (cli_parse_double("film", "--theta", optarg, 0.0, 90.0, &a->theta_deg))
				return -EINVAL;
			a->have_theta = 1;
			break;
		case 'p':
			if (!strcmp(optarg, "s"))
				a->opt.pol = FILM_POL_S;
			else if (!strcmp(optarg, "p"))
				a->opt.pol = FILM_POL_P;
			else if (!strcmp(optarg, "u"))
				a->opt.pol = FILM_POL_UNPOLARISED;
			else {
				cli_error("film", "--pol: '%s' is not s, p or u", optarg);
				return -EINVAL;
			}
			break;
		case 'l':
			if (parse_lambda(optarg, &a->grid))
				return -EINVAL;
			break;
		case 'm':
			if (!strcmp(optarg, "coherent"))
				a->opt.mode = FILM_COHERENT;
			else if (!strcmp(optarg, "incoherent"))
				a->opt.mode = FILM_INCOHERENT;
			else if (!strcmp(optarg, "partial"))
				a->opt.mode = FILM_PARTIAL;
			else {
				cli_error("film", "--mode: '%s' is not coherent, incoherent or partial",
					  optarg);
				return -EINVAL;
			}
			break;
		case 'j':
			if (cli_parse_double("film", "--jitter", optarg, 0.0, 1e6, &a->opt.jitter_nm))
				return -EINVAL;
			break;
		case 'n':
			if (cli_parse_int("film", "--samples", optarg, 1, 1000000, &a->opt.samples))
				return -EINVAL;
			break;
		case 's':
			if (cli_parse_u64("film", "--seed", optarg, &a->opt.seed))
				return -EINVAL;
			break;
		case 'i':
			if (illuminant_from_name(&a->light, optarg)) {
				cli_error("film", "--illuminant: '%s' is not E, D65, A, LED-B3 or LED-B5",
					  optarg);
				return -EINVAL;
			}
			a->illuminant_name = illuminant_name(&a->light);
			break;
		case 'f':
			if (!strcmp(optarg, "csv"))
				a->json = 0;
			else if (!strcmp(optarg, "json"))
				a->json = 1;
			else {
				cli_error("film", "--format: '%s' is not csv or json", optarg);
				return -EINVAL;
			}
			break;
		case 'h':
			fputs(film_usage, stdout);
			return 1;
		default:
			return -EINVAL;
		}
	}
	if (cli_reject_positional("film", argc, argv))
		return -EINVAL;
	if (!a->stack_path || !a->have_theta) {
		cli_error("film", "%s is required (see --help)",
			  !a->stack_path ? "--stack FILE" : "--theta DEG");
		return -EINVAL;
	}
	return 0;
}

static void print_csv(const struct wavelength_grid *grid, const double *R, const double *T)
{
	printf("lambda_nm,R,T\n");
	for (int i = 0; i < grid->count; i++)
		printf("%.15g,%.15g,%.15g\n", wavelength_grid_nm(grid, i), R[i], T[i]);
}

static int print_json(const struct film_args *a, const double *R, const double *T)
{
	struct colour_weights weights;
	struct colour_report report;
	double xyz[3], *lambda;

	lambda = malloc(sizeof(*lambda) * a->grid.count);
	if (!lambda || colour_weights_init(&weights, &a->grid, &a->light)) {
		free(lambda);
		return -ENOMEM;
	}
	for (int i = 0; i < a->grid.count; i++)
		lambda[i] = wavelength_grid_nm(&a->grid, i);
	colour_spectrum_to_xyz(&weights, R, xyz);
	colour_report_from_xyz(xyz, &report);

	printf("{\"lambda_nm\":");
	cli_print_json_array(lambda, a->grid.count);
	printf(",\"R\":");
	cli_print_json_array(R, a->grid.count);
	printf(",\"T\":");
	cli_print_json_array(T, a->grid.count);
	printf(",\"color\":");
	colour_report_print_json(&report, a->illuminant_name);
	printf("}\n");
	colour_weights_free(&weights);
	free(lambda);
	return 0;
}

int cmd_film(int argc, char **argv)
{
	struct film_args a;
	struct film_stack stack;
	char err[512];
	double *R = NULL, *T = NULL;
	char *text;
	int ret, status = PEARLRIG_EXIT_BAD_INPUT;

	ret = parse_film_args(argc, argv, &a);
	if (ret)
		return ret > 0 ? PEARLRIG_EXIT_OK : PEARLRIG_EXIT_BAD_INPUT;
	text = cli_read_text_file("film", "--stack", a.stack_path, STACK_FILE_MAX_BYTES);
	if (!text)
		return PEARLRIG_EXIT_BAD_INPUT;
	ret = film_stack_parse(&stack, text, a.stack_path, err, sizeof(err));
	free(text);
	if (ret) {
		fprintf(stderr, "pearlrig film: %s\n", err);
		status = ret == -ENOMEM ? PEARLRIG_EXIT_INTERNAL : PEARLRIG_EXIT_BAD_INPUT;
		goto out_free_stack;
	}

	status = PEARLRIG_EXIT_INTERNAL;
	R = malloc(sizeof(*R) * a.grid.count);
	T = malloc(sizeof(*T) * a.grid.count);
	if (!R || !T)
		goto out_free_stack;
	ret = film_spectrum(&stack, &a.grid, a.theta_deg * M_PI / 180.0, &a.opt, R, T, NULL);
	if (ret) {
		cli_error("film", "cannot compute the spectrum: %s", strerror(-ret));
		goto out_free_stack;
	}
	if (a.json) {
		if (print_json(&a, R, T))
			goto out_free_stack;
	} else {
		print_csv(&a.grid, R, T);
	}
	status = fflush(stdout) == 0 ? PEARLRIG_EXIT_OK : PEARLRIG_EXIT_FAILED;
out_free_stack:
	free(R);
	free(T);
	film_stack_free(&stack);
	return status;
}
