/* pearlrig evaluate: grade a fresh simulated population through the whole rig (evaluation.h)
 * and score the grades against the sim's truth graded by the same table. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "cli.h"
#include "commands.h"
#include "evaluation.h"
#include "grader.h"
#include "jpeg_error.h"
#include "pearl_fit.h"
#include "signals.h"
#include "station.h"

static const char evaluate_usage[] =
	"Usage: pearlrig evaluate --rig FILE --count N --seed S [--threads T]\n"
	"                         [--perturb SPEC]... [--format text|json] [--quiet]\n"
	"\n"
	"Runs the simulated rig on N pearls of a fresh population (the [feeder] population with\n"
	"its seed replaced by S), grades each from its frames exactly as the station and pearlrig\n"
	"grade do, grades the sim's truth of each pearl with the same table (true diameter, shape\n"
	"class of the true shape, albedo = body colour x diffuse strength, overtone from the true\n"
	"aragonite thickness, true roughness, the density of the true spots the fit can see), and\n"
	"prints: overall grade exact accuracy, the share more than one grade off, each factor's\n"
	"exact accuracy and confusion matrix (rows truth, columns graded), the parameter errors\n"
	"(diameter mm, aragonite nm, ln m, blemish density per mm2: mean and 95th percentile of\n"
	"|fit - truth|, and the mean signed error), whether the reported uncertainties hold (ln\n"
	"m's, the diameter's and the aragonite's error over its stderr: rms and how many beyond\n"
	"2; the mean grade confidence against the share graded exactly), the ungradable count by\n"
	"reason, and pearls per second.\n"
	"Accuracy is over the graded pearls; ungradable ones are counted apart.\n"
	"\n"
	"Perturbations the fitting model does not contain (the robustness study; may repeat):\n"
	"  jpeg:Q           baseline JPEG at quality Q (1..100) of every frame\n"
	"  defocus:SIGMA    a Gaussian blur of SIGMA px (the sensor noise it smooths put back)\n"
	"  noise:FACTOR     the sensor noise's standard deviation times FACTOR (e.g. 2)\n"
	"  cast:R,G,B       a colour cast: each channel times its factor (clipped at full scale)\n"
	"  offset:MM        pearls anywhere within MM of the seat (the population's jitter)\n"
	"\n"
	"  --rig FILE       a simulated rig (lights, camera and feeder driver sim)\n"
	"  --count N        pearls to grade\n"
	"  --seed S         the population seed\n"
	"  --threads T      grading threads (default: the online CPUs)\n"
	"  --format F       text (default) or json (one object)\n"
	"  --quiet          no line per pearl on stderr\n"
	"Exit: 0 done (also after SIGINT: the pearls so far are scored), 2 bad options/config,\n"
	"3 the rig failed, 4 internal error.\n";

#define LABELS_MAX (GRADE_MAX_COLOURS + 2)

static double now_s(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* ---- statistics ----------------------------------------------------------------------------- */

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;

	return (x > y) - (x < y);
}

struct err_stats {
	int n;
	double mean_abs, p95_abs, bias;
};

static struct err_stats error_stats(const struct evaluation_row *rows, int count, size_t offset)
{
	struct err_stats st = { 0 };
	double *v = malloc(sizeof(double) * (size_t)(count > 0 ? count : 1)), sum = 0, sum_abs = 0;

	if (!v)
		return st;
	for (int i = 0; i < count; i++) {
		double e;

		if (!rows[i].graded)
			continue;
		e = *(const double *)(const void *)((const char *)&rows[i] + offset);
		if (!isfinite(e))
			continue;
		sum += e;
		sum_abs += fabs(e);
		v[st.n++] = fabs(e);
	}
	if (st.n) {
		qsort(v, (size_t)st.n, sizeof(double), cmp_double);
		st.mean_abs = sum_abs / st.n;
		st.bias = sum / st.n;
		/* the nearest-rank 95th percentile */
		st.p95_abs = v[(int)ceil(0.95 * st.n) - 1];
	}
	free(v);
	return st;
}

struct factor {
	const char *name;
	size_t offset;            /* of the int[2] in eval_row */
	int labels;
	const char *label[LABELS_MAX];
};

static int factor_value(const struct evaluation_row *r, const struct factor *f, int which)
{
	return ((const int *)(const void *)((const char *)r + f->offset))[which];
}

static void factor_counts(const struct evaluation_row *rows, int count, const struct factor *f,
			  int *exact, int *n, int matrix[LABELS_MAX][LABELS_MAX])
{
	*exact = *n = 0;
	memset(matrix, 0, sizeof(int) * LABELS_MAX * LABELS_MAX);
	for (int i = 0; i < count; i++) {
		int t, g;

		if (!rows[i].graded)
			continue;
		t = factor_value(&rows[i], f, 0);
		g = factor_value(&rows[i], f, 1);
		(*n)++;
		*exact += t == g;
		if (t >= 0 && t < f->labels && g >= 0 && g < f->labels)
			matrix[t][g]++;
	}
}

static double share(int a, int b)
{
	return b ? (double)a / b : NAN;
}

static void print_number_json(double v)
{
	if (isfinite(v))
		printf("%.6g", v);
	else
		fputs("null", stdout);
}

/* The κ the fitter took the grain's part out with: under a jpeg:Q perturbation JPEG's at
 * the scale of Q's luma table (the encoder's, IJG's). */
static void fitter_kappa(const struct grader *g, const struct grader_perturb *p, double *k,
			 double *k_sd)
{
	double scale = p->jpeg_quality > 0 ? jpeg_error_ijg_scale(p->jpeg_quality) : 0;

	pearl_fit_grain_kappa(&g->fit_options, scale, k, k_sd);
}

static void report(const struct grader *g, const struct evaluation_row *rows, int n,
		   uint64_t seed, const struct grader_perturb *p, int threads,
		   double seconds, bool json, const char *perturb_text)
{
	const struct grade_table *t = &g->table;
	int done = 0, captured = 0, graded = 0, off_by_more = 0, size_exact = 0;
	int matrix[LABELS_MAX][LABELS_MAX], exact, fn;
	char reasons[16][32];
	int reason_count[16], reasons_n = 0, capture_failed = 0;
	double fit_seconds = 0;
	static const struct {
		const char *name;
		size_t offset;
	} errs[] = {
		{ "diameter_mm", offsetof(struct evaluation_row, err_diameter_mm) },
		{ "aragonite_nm", offsetof(struct evaluation_row, err_aragonite_nm) },
		{ "ln_m", offsetof(struct evaluation_row, err_ln_m) },
		{ "blemish_density_per_mm2", offsetof(struct evaluation_row, err_blemish) },
	};
	struct factor factors[6] = {
		{ "grade", offsetof(struct evaluation_row, grade), t->grade_count, { 0 } },
		{ "luster", offsetof(struct evaluation_row, luster), t->luster_count, { 0 } },
		{ "surface", offsetof(struct evaluation_row, surface), t->surface_count, { 0 } },
		{ "shape", offsetof(struct evaluation_row, shape), (int)SHAPE_BAROQUE + 1, { 0 } },
		{ "body_colour", offsetof(struct evaluation_row, body), t->body_colour_count + 1, { 0 } },
		{ "overtone", offsetof(struct evaluation_row, overtone), t->overtone_count + 2, { 0 } },
	};

	for (int k = 0; k < t->grade_count; k++)
		factors[0].label[k] = t->grade[k].name;
	for (int k = 0; k < t->luster_count; k++)
		factors[1].label[k] = t->luster[k].name;
	for (int k = 0; k < t->surface_count; k++)
		factors[2].label[k] = t->surface[k].name;
	for (int k = 0; k <= (int)SHAPE_BAROQUE; k++)
		factors[3].label[k] = vision_shape_name((enum pearl_shape_class)k);
	for (int k = 0; k < t->body_colour_count; k++)
		factors[4].label[k] = t->body_colour[k].name;
	factors[4].label[t->body_colour_count] = GRADE_COLOUR_OTHER;
	for (int k = 0; k < t->overtone_count; k++)
		factors[5].label[k] = t->overtone[k].name;
	factors[5].label[t->overtone_count] = GRADE_COLOUR_OTHER;
	factors[5].label[t->overtone_count + 1] = GRADE_OVERTONE_NONE;

	for (int i = 0; i < n; i++) {
		const struct evaluation_row *r = &rows[i];

		if (!r->done)
			continue;
		done++;
		if (!r->captured) {
			capture_failed++;
			continue;
		}
		captured++;
		fit_seconds += r->seconds;
		if (r->graded) {
			graded++;
			off_by_more += abs(r->grade[1] - r->grade[0]) > 1;
			size_exact += r->size_mm[0] == r->size_mm[1];
			continue;
		}
		{
			int k;

			for (k = 0; k < reasons_n; k++)
				if (!strcmp(reasons[k], r->status))
					break;
			if (k == reasons_n && reasons_n < 16) {
				snprintf(reasons[reasons_n], sizeof(reasons[0]), "%s", r->status);
				reason_count[reasons_n++] = 0;
			}
			if (k < 16)
				reason_count[k]++;
		}
	}

	if (!json) {
		printf("pearls %d (captured %d, graded %d, ungradable %d, capture failed %d), seed "
		       "%llu, perturb %s\n", done, captured, graded, captured - graded,
		       capture_failed, (unsigned long long)seed, perturb_text);
		factor_counts(rows, n, &factors[0], &exact, &fn, matrix);
		printf("grade exact %.4f (%d/%d)\n", share(exact, fn), exact, fn);
		printf("more than one grade off %.4f (%d/%d)\n", share(off_by_more, graded),
		       off_by_more, graded);
		for (int f = 1; f < 6; f++) {
			factor_counts(rows, n, &factors[f], &exact, &fn, matrix);
			printf("%s exact %.4f (%d/%d)\n", factors[f].name, share(exact, fn), exact, fn);
		}
		printf("size exact %.4f (%d/%d)\n", share(size_exact, graded), size_exact, graded);
		for (size_t e = 0; e < sizeof(errs) / sizeof(errs[0]); e++) {
			struct err_stats st = error_stats(rows, n, errs[e].offset);

			printf("%s error: mean %.4g, p95 %.4g, bias %+.4g (n %d)\n", errs[e].name,
			       st.mean_abs, st.p95_abs, st.bias, st.n);
		}
		{
			struct evaluation_kappa ks = evaluation_kappa(rows, n);
			double k, k_sd;

			fitter_kappa(g, p, &k, &k_sd);
			printf("grain kappa implied %.3f rms, sd %.3f (n %d fitted pearls with grain; "
			       "the fitter's %.2f +- %.2f%s)\n", ks.rms, ks.sd, ks.n, k, k_sd,
			       p->jpeg_quality > 0 ? ", JPEG's" : "");
		}
		{
			struct evaluation_calibration cal = evaluation_calibration(rows, n);

			for (int q = 0; q < EVALUATION_Z_COUNT; q++)
				printf("%s error over its stderr: rms %.2f, |z| > 2 on %d of %d (a "
				       "normal's 4.6 %%)\n", evaluation_z_name[q], cal.z[q].rms,
				       cal.z[q].over_2, cal.z[q].n);
			printf("grade confidence: mean %.3f against %.3f graded exactly\n",
			       cal.confidence_mean, cal.exact_share);
		}
		printf("ungradable %d", captured - graded);
		for (int k = 0; k < reasons_n; k++)
			printf("%s %s %d", k ? "," : ":", reasons[k], reason_count[k]);
		putchar('\n');
		printf("speed %.3f pearls/s (%d in %.1f s, %d grading threads); grading %.3f s per "
		       "pearl on one core\n", seconds > 0 ? done / seconds : 0.0, done, seconds,
		       threads, captured ? fit_seconds / captured : 0.0);
		for (int f = 0; f < 6; f++) {
			factor_counts(rows, n, &factors[f], &exact, &fn, matrix);
			printf("confusion %s (rows truth, columns graded):\n%-20s", factors[f].name, "");
			for (int j = 0; j < factors[f].labels; j++)
				printf(" %10.10s", factors[f].label[j]);
			putchar('\n');
			for (int i = 0; i < factors[f].labels; i++) {
				printf("%-20.20s", factors[f].label[i]);
				for (int j = 0; j < factors[f].labels; j++)
					printf(" %10d", matrix[i][j]);
				putchar('\n');
			}
		}
		return;
	}

	printf("{\"pearls\":%d,\"captured\":%d,\"graded\":%d,\"capture_failed\":%d,\"seed\":%llu,"
	       "\"perturb\":{\"jpeg_quality\":%d,\"defocus_px\":%.6g,\"noise_factor\":%.6g,"
	       "\"cast\":[%.6g,%.6g,%.6g],\"offset_mm\":%.6g},", done, captured, graded,
	       capture_failed, (unsigned long long)seed, p->jpeg_quality, p->defocus_px,
	       p->noise_factor, p->cast[0], p->cast[1], p->cast[2], p->offset_mm);
	printf("\"ungradable\":{\"total\":%d,\"reasons\":{", captured - graded);
	for (int k = 0; k < reasons_n; k++)
		printf("%s\"%s\":%d", k ? "," : "", reasons[k], reason_count[k]);
	printf("}},\"accuracy\":{");
	for (int f = 0; f < 6; f++) {
		factor_counts(rows, n, &factors[f], &exact, &fn, matrix);
		printf("%s\"%s_exact\":", f ? "," : "", factors[f].name);
		print_number_json(share(exact, fn));
	}
	printf(",\"grade_more_than_one_off\":");
	print_number_json(share(off_by_more, graded));
	printf(",\"size_exact\":");
	print_number_json(share(size_exact, graded));
	printf("},\"errors\":{");
	for (size_t e = 0; e < sizeof(errs) / sizeof(errs[0]); e++) {
		struct err_stats st = error_stats(rows, n, errs[e].offset);

		printf("%s\"%s\":{\"n\":%d,\"mean_abs\":", e ? "," : "", errs[e].name, st.n);
		print_number_json(st.n ? st.mean_abs : NAN);
		printf(",\"p95_abs\":");
		print_number_json(st.n ? st.p95_abs : NAN);
		printf(",\"bias\":");
		print_number_json(st.n ? st.bias : NAN);
		putchar('}');
	}
	{
		struct evaluation_kappa ks = evaluation_kappa(rows, n);
		double k, k_sd;

		fitter_kappa(g, p, &k, &k_sd);
		printf("},\"grain_kappa\":{\"n\":%d,\"rms\":", ks.n);
		print_number_json(ks.rms);
		printf(",\"sd\":");
		print_number_json(ks.sd);
		printf(",\"fitter\":%.6g,\"fitter_sd\":%.6g", k, k_sd);
	}
	{
		struct evaluation_calibration cal = evaluation_calibration(rows, n);

		printf("},\"calibration\":{");
		for (int q = 0; q < EVALUATION_Z_COUNT; q++) {
			printf("\"%s\":{\"n\":%d,\"z_rms\":", evaluation_z_name[q], cal.z[q].n);
			print_number_json(cal.z[q].rms);
			printf(",\"z_over_2\":%d},", cal.z[q].over_2);
		}
		printf("\"confidence_mean\":");
		print_number_json(cal.confidence_mean);
		printf(",\"exact_share\":");
		print_number_json(cal.exact_share);
	}
	printf("},\"confusion\":{");
	for (int f = 0; f < 6; f++) {
		factor_counts(rows, n, &factors[f], &exact, &fn, matrix);
		printf("%s\"%s\":{\"labels\":[", f ? "," : "", factors[f].name);
		for (int j = 0; j < factors[f].labels; j++)
			printf("%s\"%s\"", j ? "," : "", factors[f].label[j]);
		printf("],\"truth_by_graded\":[");
		for (int i = 0; i < factors[f].labels; i++) {
			printf("%s[", i ? "," : "");
			for (int j = 0; j < factors[f].labels; j++)
				printf("%s%d", j ? "," : "", matrix[i][j]);
			putchar(']');
		}
		printf("]}");
	}
	printf("},\"speed\":{\"pearls_per_second\":");
	print_number_json(seconds > 0 ? done / seconds : NAN);
	printf(",\"seconds\":%.6g,\"threads\":%d,\"grade_seconds_per_pearl\":", seconds, threads);
	print_number_json(captured ? fit_seconds / captured : NAN);
	printf("}}\n");
}

int cmd_evaluate(int argc, char **argv)
{
	enum { O_RIG = 256, O_COUNT, O_SEED, O_THREADS, O_PERTURB, O_FORMAT, O_QUIET };
	static const struct option longopts[] = {
		{ "rig", required_argument, NULL, O_RIG },
		{ "count", required_argument, NULL, O_COUNT },
		{ "seed", required_argument, NULL, O_SEED },
		{ "threads", required_argument, NULL, O_THREADS },
		{ "perturb", required_argument, NULL, O_PERTURB },
		{ "format", required_argument, NULL, O_FORMAT },
		{ "quiet", no_argument, NULL, O_QUIET },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	const char *rig_path = NULL;
	struct grader_perturb perturb;
	struct rig_config *cfg = NULL;
	struct grader *g = NULL;
	struct evaluation_row *rows = NULL;
	bool quiet = false;
	struct rig rig;
	bool have_seed = false, json = false, hardware = false, rig_opened = false;
	char err[2048], cache_buf[4096], perturb_text[512] = "";
	const char *cache;
	uint64_t seed = 0;
	int c, ret, count = 0, threads = evaluation_default_threads();
	int exit_code = PEARLRIG_EXIT_OK;
	double t0;

	grader_perturb_default(&perturb);
	optind = 1;
	while ((c = cli_getopt("evaluate", argc, argv, ":h", longopts)) != -1) {
		switch (c) {
		case 'h':
			fputs(evaluate_usage, stdout);
			return PEARLRIG_EXIT_OK;
		case O_RIG:
			rig_path = optarg;
			break;
		case O_COUNT:
			if (cli_parse_int("evaluate", "--count", optarg, 1, 10000000, &count))
				return PEARLRIG_EXIT_BAD_INPUT;
			break;
		case O_SEED:
			if (cli_parse_u64("evaluate", "--seed", optarg, &seed))
				return PEARLRIG_EXIT_BAD_INPUT;
			have_seed = true;
			break;
		case O_THREADS:
			if (cli_parse_int("evaluate", "--threads", optarg, 1, EVALUATION_MAX_THREADS, &threads))
				return PEARLRIG_EXIT_BAD_INPUT;
			break;
		case O_PERTURB:
			if (grader_perturb_parse(optarg, &perturb, err, sizeof(err))) {
				cli_error("evaluate", "%s", err);
				return PEARLRIG_EXIT_BAD_INPUT;
			}
			snprintf(perturb_text + strlen(perturb_text),
				 sizeof(perturb_text) - strlen(perturb_text), "%s%s",
				 perturb_text[0] ? " " : "", optarg);
			break;
		case O_FORMAT:
			if (strcmp(optarg, "json") && strcmp(optarg, "text")) {
				cli_error("evaluate", "--format '%s': use text or json", optarg);
				return PEARLRIG_EXIT_BAD_INPUT;
			}
			json = !strcmp(optarg, "json");
			break;
		case O_QUIET:
			quiet = true;
			break;
		default:
			return PEARLRIG_EXIT_BAD_INPUT;
		}
	}
	if (cli_reject_positional("evaluate", argc, argv))
		return PEARLRIG_EXIT_BAD_INPUT;
	if (!rig_path || !count || !have_seed) {
		cli_error("evaluate", "%s is required (see --help)",
			  !rig_path ? "--rig FILE" : !count ? "--count N" : "--seed S");
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	ret = station_load_config("evaluate", rig_path, &cfg);
	if (ret)
		return ret;
	if (!rig_config_all_sim(cfg)) {
		cli_error("evaluate", "%s: evaluate runs the simulated rig: [lights], [camera] and "
			  "[feeder] need driver = sim", cfg->path);
		exit_code = PEARLRIG_EXIT_BAD_INPUT;
		goto out_free;
	}
	/* a fresh population: the seed replaced, exactly count pearls */
	cfg->population.seed = seed;
	cfg->feeder.seed = seed;
	cfg->population.count = count;
	cfg->feeder.population = count;
	if (perturb.offset_mm > 0)
		cfg->population.position_jitter_mm = perturb.offset_mm;

	cache = cli_cache_dir(cache_buf, sizeof(cache_buf));
	ret = grader_open(&g, cfg, cache, err, sizeof(err));
	if (ret) {
		cli_error("evaluate", "%s", err);
		exit_code = ret == -EINVAL ? PEARLRIG_EXIT_BAD_INPUT : PEARLRIG_EXIT_INTERNAL;
		goto out_free;
	}
	if (signals_install()) {
		cli_error("evaluate", "cannot install signal handlers: %s", strerror(errno));
		exit_code = PEARLRIG_EXIT_INTERNAL;
		goto out_free;
	}
	ret = rig_open(&rig, cfg, RIG_ALL, cache, err, sizeof(err));
	if (ret) {
		cli_error("evaluate", "%s", err);
		exit_code = station_open_exit(ret);
		goto out_free;
	}
	rig_opened = true;

	rows = calloc((size_t)count, sizeof(*rows));
	if (!rows) {
		cli_error("evaluate", "out of memory for %d pearls", count);
		exit_code = PEARLRIG_EXIT_INTERNAL;
		goto out_free;
	}
	fprintf(stderr, "pearlrig evaluate: %s: %d pearls, seed %llu, %d grading threads, bank "
		"%d tables (%d built), grade table %s\n", cfg->path, count,
		(unsigned long long)seed, threads, g->bank.count, g->tables_built, g->table_path);

	t0 = now_s();
	ret = evaluation_run(g, &rig, &perturb, seed, count, threads, quiet, rows, &hardware, err,
			     sizeof(err));
	rig_close(&rig); /* lights off */
	rig_opened = false;
	if (ret) {
		cli_error("evaluate", "%s", err);
		exit_code = hardware ? PEARLRIG_EXIT_HARDWARE : PEARLRIG_EXIT_INTERNAL;
	}
	if (signals_stop_requested)
		fprintf(stderr, "pearlrig evaluate: stopped by a signal; scoring the pearls so far\n");
	report(g, rows, count, seed, &perturb, threads, now_s() - t0, json,
	       perturb_text[0] ? perturb_text : "none");
out_free:
	if (rig_opened)
		rig_close(&rig);
	free(rows);
	grader_close(g);
	free(cfg);
	return exit_code;
}
