/* pearlrig evaluate: grade a fresh simulated population through the whole rig and score the
 * grades against the sim's truth graded by the same table. The rig captures one pearl at a
 * time (rig_capture is sequential, as on a real rig); a pool of threads grades the captured
 * pearls meanwhile, one pearl per thread (pearl_fit is single-threaded). */
#include <errno.h>
#include <math.h>
#include <omp.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "cli.h"
#include "commands.h"
#include "grader.h"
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
	"|fit - truth|, and the mean signed error), the ungradable count by reason, and pearls\n"
	"per second. Accuracy is over the graded pearls; ungradable ones are counted apart.\n"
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

#define MAX_THREADS 64
#define LABELS_MAX (GRADE_MAX_COLOURS + 2)

struct eval_row {
	bool done;              /* this pearl went through (captured, or failed capture) */
	bool captured, graded;
	char status[32];        /* fit status, "capture" for a capture failure */
	char reason[320];
	uint64_t pearl_id;
	int grade[2], luster[2], surface[2], shape[2], body[2], overtone[2]; /* truth, graded */
	double size_mm[2];
	double err_diameter_mm, err_aragonite_nm, err_ln_m, err_blemish;
	double roughness_m[2], ln_m_stderr, grain; /* truth, fitted; the truth's grain control */
	double grain_tilt_rad, shape_tilt_rad;    /* the fit's */
	double roughness_fit_m; /* the fit's m before the grain's broadening is taken out */
	double kappa;   /* the grain broadening's κ the truth implies (NAN: none), below */
	double seconds, confidence;
};

struct eval_slot {
	struct camera_frame frames[RIG_MAX_STEPS];
	int index;
	struct sim_pearl_truth truth;
};

struct eval {
	const struct grader *g;
	const struct grader_perturb *perturb;
	uint64_t seed;
	int count;
	bool quiet;
	struct eval_slot *slots;
	int slot_count;
	int *queue, q_head, q_len;  /* slots captured, waiting to be graded */
	int *free_slots, free_len;
	bool producer_done;
	int worker_error;           /* a negative errno from a worker (out of memory) */
	int graded_so_far, done_so_far;
	pthread_mutex_t lock;
	pthread_cond_t ready, freed;
	struct eval_row *rows;
};

static double now_s(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* Index of a colour name in the table's list; count = "other"/"none" and the rest after. */
static int colour_index(const struct grade_colour *list, int count, const char *name)
{
	for (int i = 0; i < count; i++)
		if (!strcmp(list[i].name, name))
			return i;
	if (!strcmp(name, GRADE_OVERTONE_NONE))
		return count + 1;
	return count; /* GRADE_COLOUR_OTHER */
}


/* The κ of the fitter's grain correction (pearl_fit_options.grain_kappa) this pearl's truth
 * implies: m_fit² = m² + 2 (κ σ_t)², from the fit's raw roughness and grain tilt, for a fit
 * that explains the frames (graded or not identifiable) with grain enough to tell (σ_t ≥
 * 0.02 rad); NAN otherwise. */
#define KAPPA_MIN_TILT_RAD 0.02

static double implied_kappa(const struct pearl_fit_result *fit, double m_true)
{
	double mf = fit->roughness_fit_m, st = fit->grain_tilt_rad;

	if ((fit->status != FIT_OK && fit->status != FIT_NOT_IDENTIFIABLE) || !(mf > 0) ||
	    !(st >= KAPPA_MIN_TILT_RAD) || !(m_true > 0))
		return NAN;
	return sqrt(fmax(0, mf * mf - m_true * m_true) / 2) / st;
}

static void grade_one(struct eval *ev, struct eval_slot *slot, struct grader_result *res)
{
	const struct grader *g = ev->g;
	const struct grade_table *t = &g->table;
	struct eval_row *row = &ev->rows[slot->index];
	struct image *imgs[RIG_MAX_STEPS];
	const struct image *cimgs[RIG_MAX_STEPS];
	struct grade_inputs truth_in;
	struct grade_result truth_grade;
	int n = g->cfg->step_count, ret;

	row->kappa = NAN; /* until the fit says otherwise */
	for (int i = 0; i < n; i++) {
		imgs[i] = &slot->frames[i].rgb;
		cimgs[i] = imgs[i];
	}
	ret = grader_perturb_apply(g, ev->perturb, imgs, n, ev->seed, (uint64_t)slot->index);
	if (!ret)
		ret = grader_truth_inputs(g, &slot->truth, &truth_in);
	if (!ret) {
		ret = grader_grade_frames(g, cimgs, n,
					  ev->perturb->jpeg_quality > 0 ? GRADER_SOURCE_8BIT :
									   GRADER_SOURCE_SENSOR,
					  NULL, NULL, res);
		if (ret && ret != -ENOMEM) {
			/* the fitter refused frames the grader checked: a bug to report, not a
			 * reason to stop scoring the others */
			snprintf(res->status_name, sizeof(res->status_name), "fit-error");
			res->graded = false;
			ret = 0;
		}
	}
	if (ret) {
		pthread_mutex_lock(&ev->lock);
		ev->worker_error = ret;
		pthread_mutex_unlock(&ev->lock);
		return;
	}
	grade_classify(t, &truth_in, &truth_grade);
	row->captured = true;
	row->graded = res->graded;
	row->seconds = res->seconds;
	snprintf(row->status, sizeof(row->status), "%s", res->status_name);
	snprintf(row->reason, sizeof(row->reason), "%s", res->reason);
	row->grade[0] = truth_grade.grade;
	row->luster[0] = truth_grade.luster;
	row->surface[0] = truth_grade.surface;
	row->shape[0] = truth_grade.shape;
	row->body[0] = colour_index(t->body_colour, t->body_colour_count, truth_grade.body_colour);
	row->overtone[0] = colour_index(t->overtone, t->overtone_count, truth_grade.overtone);
	row->size_mm[0] = truth_grade.size_mm;
	row->roughness_m[0] = truth_in.roughness_m;
	row->grain = slot->truth.grain;
	row->roughness_fit_m = res->fit.roughness_fit_m;
	row->grain_tilt_rad = res->fit.grain_tilt_rad;
	if (strcmp(res->status_name, "fit-error"))
		row->kappa = implied_kappa(&res->fit, truth_in.roughness_m);
	if (!res->graded)
		return;
	row->grade[1] = res->grade.grade;
	row->luster[1] = res->grade.luster;
	row->surface[1] = res->grade.surface;
	row->shape[1] = res->grade.shape;
	row->body[1] = colour_index(t->body_colour, t->body_colour_count, res->grade.body_colour);
	row->overtone[1] = colour_index(t->overtone, t->overtone_count, res->grade.overtone);
	row->size_mm[1] = res->grade.size_mm;
	row->confidence = res->confidence;
	row->err_diameter_mm = res->inputs.diameter_mm - truth_in.diameter_mm;
	row->err_aragonite_nm = res->fit.param[FIT_ARAGONITE_NM].value -
				slot->truth.nacre.aragonite_nm;
	row->err_ln_m = log(res->inputs.roughness_m) - log(truth_in.roughness_m);
	row->roughness_m[1] = res->inputs.roughness_m;
	row->ln_m_stderr = res->fit.ln_roughness_stderr;
	row->shape_tilt_rad = res->fit.shape_tilt_rad;
	row->err_blemish = res->inputs.blemish_density_per_mm2 - truth_in.blemish_density_per_mm2;
}

static void *worker(void *arg)
{
	struct eval *ev = arg;
	struct grader_result *res = malloc(sizeof(*res));

	omp_set_num_threads(1); /* one pearl per thread; the threads fill the cores */
	for (;;) {
		struct eval_slot *slot;
		struct eval_row *row;
		int s;

		pthread_mutex_lock(&ev->lock);
		while (!ev->q_len && !ev->producer_done)
			pthread_cond_wait(&ev->ready, &ev->lock);
		if (!ev->q_len) {
			pthread_mutex_unlock(&ev->lock);
			break;
		}
		s = ev->queue[ev->q_head];
		ev->q_head = (ev->q_head + 1) % ev->slot_count;
		ev->q_len--;
		pthread_mutex_unlock(&ev->lock);

		slot = &ev->slots[s];
		row = &ev->rows[slot->index];
		if (res)
			grade_one(ev, slot, res);

		pthread_mutex_lock(&ev->lock);
		if (!res)
			ev->worker_error = -ENOMEM;
		row->done = true;
		ev->done_so_far++;
		ev->graded_so_far += row->graded;
		if (!ev->quiet) {
			const struct grade_table *t = &ev->g->table;

			if (row->graded)
				fprintf(stderr, "pearl %d/%d (id %llu): %s, truth %s, luster %s/%s "
					"(m %.4f / %.4f, stderr of ln m %.3f; grain %.2f, tilt %.3f rad, "
					"smooth part %.3f rad; m before the grain's part %.4f, "
					"kappa implied %.2f), surface %s/%s, confidence %.2f, %.2f s\n",
					slot->index + 1, ev->count, (unsigned long long)row->pearl_id,
					t->grade[row->grade[1]].name, t->grade[row->grade[0]].name,
					t->luster[row->luster[1]].name, t->luster[row->luster[0]].name,
					row->roughness_m[1], row->roughness_m[0], row->ln_m_stderr,
					row->grain, row->grain_tilt_rad, row->shape_tilt_rad,
					row->roughness_fit_m, row->kappa,
					t->surface[row->surface[1]].name, t->surface[row->surface[0]].name,
					row->confidence, row->seconds);
			else if (row->captured)
				fprintf(stderr, "pearl %d/%d (id %llu): ungradable (%s), truth %s "
					"(m %.4f, grain %.2f; fit: m before the grain's part %.4f, "
					"tilt %.3f rad, kappa implied %.2f), %.2f s\n",
					slot->index + 1, ev->count, (unsigned long long)row->pearl_id,
					row->reason, t->grade[row->grade[0]].name, row->roughness_m[0],
					row->grain, row->roughness_fit_m, row->grain_tilt_rad, row->kappa,
					row->seconds);
		}
		ev->free_slots[ev->free_len++] = s;
		pthread_cond_signal(&ev->freed);
		pthread_mutex_unlock(&ev->lock);
	}
	free(res);
	return NULL;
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

static struct err_stats error_stats(const struct eval_row *rows, int count, size_t offset)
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

static int factor_value(const struct eval_row *r, const struct factor *f, int which)
{
	return ((const int *)(const void *)((const char *)r + f->offset))[which];
}

static void factor_counts(const struct eval_row *rows, int count, const struct factor *f,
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

/* κ over the pearls: its rms (the correction takes κ², so the rms is the κ that leaves ln m
 * unbiased on average) and its standard deviation (the spread one pearl's has). */
struct kappa_stats {
	int n;
	double rms, sd;
};

static struct kappa_stats kappa_stats(const struct eval_row *rows, int n)
{
	struct kappa_stats ks = { 0, NAN, NAN };
	double sum = 0, sum2 = 0;

	for (int i = 0; i < n; i++)
		if (rows[i].done && rows[i].captured && isfinite(rows[i].kappa)) {
			sum += rows[i].kappa;
			sum2 += rows[i].kappa * rows[i].kappa;
			ks.n++;
		}
	if (ks.n > 0)
		ks.rms = sqrt(sum2 / ks.n);
	if (ks.n > 1)
		ks.sd = sqrt(fmax(0, (sum2 - sum * sum / ks.n) / (ks.n - 1)));
	return ks;
}

static void print_number_json(double v)
{
	if (isfinite(v))
		printf("%.6g", v);
	else
		fputs("null", stdout);
}

static void report(const struct eval *ev, const struct grader_perturb *p, int threads,
		   double seconds, bool json, const char *perturb_text)
{
	const struct grade_table *t = &ev->g->table;
	const struct eval_row *rows = ev->rows;
	int n = ev->count, done = 0, captured = 0, graded = 0, off_by_more = 0, size_exact = 0;
	int matrix[LABELS_MAX][LABELS_MAX], exact, fn;
	char reasons[16][32];
	int reason_count[16], reasons_n = 0, capture_failed = 0;
	double fit_seconds = 0;
	static const struct {
		const char *name;
		size_t offset;
	} errs[] = {
		{ "diameter_mm", offsetof(struct eval_row, err_diameter_mm) },
		{ "aragonite_nm", offsetof(struct eval_row, err_aragonite_nm) },
		{ "ln_m", offsetof(struct eval_row, err_ln_m) },
		{ "blemish_density_per_mm2", offsetof(struct eval_row, err_blemish) },
	};
	struct factor factors[6] = {
		{ "grade", offsetof(struct eval_row, grade), t->grade_count, { 0 } },
		{ "luster", offsetof(struct eval_row, luster), t->luster_count, { 0 } },
		{ "surface", offsetof(struct eval_row, surface), t->surface_count, { 0 } },
		{ "shape", offsetof(struct eval_row, shape), (int)SHAPE_BAROQUE + 1, { 0 } },
		{ "body_colour", offsetof(struct eval_row, body), t->body_colour_count + 1, { 0 } },
		{ "overtone", offsetof(struct eval_row, overtone), t->overtone_count + 2, { 0 } },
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
		const struct eval_row *r = &rows[i];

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
		       capture_failed, (unsigned long long)ev->seed, perturb_text);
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
			struct kappa_stats ks = kappa_stats(rows, n);

			printf("grain kappa implied %.3f rms, sd %.3f (n %d fitted pearls with grain; "
			       "the fitter's %.2f +- %.2f)\n", ks.rms, ks.sd, ks.n,
			       ev->g->fit_options.grain_kappa, ev->g->fit_options.grain_kappa_sd);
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
	       capture_failed, (unsigned long long)ev->seed, p->jpeg_quality, p->defocus_px,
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
		struct kappa_stats ks = kappa_stats(rows, n);

		printf("},\"grain_kappa\":{\"n\":%d,\"rms\":", ks.n);
		print_number_json(ks.rms);
		printf(",\"sd\":");
		print_number_json(ks.sd);
		printf(",\"fitter\":%.6g,\"fitter_sd\":%.6g", ev->g->fit_options.grain_kappa,
		       ev->g->fit_options.grain_kappa_sd);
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

/* ---- the run -------------------------------------------------------------------------------- */

static int run(struct eval *ev, struct rig *rig, int threads, bool *hardware, char *err,
	       size_t err_len)
{
	const struct rig_config *cfg = ev->g->cfg;
	pthread_t tid[MAX_THREADS];
	int started = 0, ret = 0;

	for (int i = 0; i < threads; i++) {
		if (pthread_create(&tid[i], NULL, worker, ev))
			break;
		started++;
	}
	if (!started) {
		snprintf(err, err_len, "cannot start a grading thread");
		return -EAGAIN;
	}
	for (int i = 0; i < ev->count && !signals_stop_requested; i++) {
		struct eval_row *row = &ev->rows[i];
		struct eval_slot *slot;
		uint64_t id = 0;
		int s, attempts = 0, cap = 0;
		char why[512] = "", off[256];

		pthread_mutex_lock(&ev->lock);
		while (!ev->free_len)
			pthread_cond_wait(&ev->freed, &ev->lock);
		s = ev->free_slots[--ev->free_len];
		ret = ev->worker_error;
		pthread_mutex_unlock(&ev->lock);
		if (ret)
			break;
		slot = &ev->slots[s];
		ret = rig->feeder.ops->next(&rig->feeder, &id, cfg->feeder_timeout_ms);
		if (ret) {
			snprintf(err, err_len, "feeder: %s", rig->feeder.error);
			*hardware = ret != -ENODATA;
			goto out_give_back;
		}
		row->pearl_id = id;
		for (int k = 0; k < cfg->step_count; k++) {
			cap = rig_capture(rig, &cfg->steps[k], &slot->frames[k], &attempts, why,
					  sizeof(why));
			if (cap)
				break;
		}
		if (rig_set_pattern(rig, -1, off, sizeof(off))) {
			snprintf(err, err_len, "%s", off);
			*hardware = true;
			ret = -EIO;
			goto out_give_back;
		}
		ret = rig->feeder.ops->eject(&rig->feeder, 0);
		if (ret) {
			snprintf(err, err_len, "feeder: cannot eject: %s", rig->feeder.error);
			*hardware = true;
			goto out_give_back;
		}
		if (cap == -EINTR) {
			ret = 0;
			goto out_give_back;
		}
		if (cap) {
			row->done = true;
			snprintf(row->status, sizeof(row->status), "capture");
			snprintf(row->reason, sizeof(row->reason), "%s", why);
			if (!ev->quiet)
				fprintf(stderr, "pearl %d/%d (id %llu): capture failed: %s\n", i + 1,
					ev->count, (unsigned long long)id, why);
			if (cap != -ETIMEDOUT && cap != -EIO && cap != -EAGAIN) {
				snprintf(err, err_len, "%s", why);
				*hardware = true;
				ret = cap;
				goto out_give_back;
			}
			pthread_mutex_lock(&ev->lock);
			ev->free_slots[ev->free_len++] = s;
			pthread_mutex_unlock(&ev->lock);
			continue;
		}
		ret = sim_world_truth(rig->world, id, &slot->truth);
		if (ret) {
			snprintf(err, err_len, "sim: no truth for pearl %llu", (unsigned long long)id);
			goto out_give_back;
		}
		/* as the station: the calibration's flat field before anything looks at them */
		if (rig->flat_field.pixels)
			for (int k = 0; k < cfg->step_count; k++)
				vision_apply_flat_field(&slot->frames[k].rgb, &rig->flat_field);
		slot->index = i;
		pthread_mutex_lock(&ev->lock);
		ev->queue[(ev->q_head + ev->q_len) % ev->slot_count] = s;
		ev->q_len++;
		pthread_cond_signal(&ev->ready);
		pthread_mutex_unlock(&ev->lock);
		continue;
out_give_back:
		pthread_mutex_lock(&ev->lock);
		ev->free_slots[ev->free_len++] = s;
		pthread_mutex_unlock(&ev->lock);
		break;
	}
	pthread_mutex_lock(&ev->lock);
	ev->producer_done = true;
	pthread_cond_broadcast(&ev->ready);
	pthread_mutex_unlock(&ev->lock);
	for (int i = 0; i < started; i++)
		pthread_join(tid[i], NULL);
	if (ev->worker_error && (!ret || ret == ev->worker_error)) {
		ret = ev->worker_error;
		snprintf(err, err_len, "grading: %s", strerror(-ret));
	}
	return ret == -ENODATA ? 0 : ret;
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
	struct eval ev;
	struct rig rig;
	bool have_seed = false, json = false, hardware = false, rig_opened = false;
	char err[2048], cache_buf[4096], perturb_text[512] = "";
	const char *cache;
	uint64_t seed = 0;
	long cpus = sysconf(_SC_NPROCESSORS_ONLN);
	int c, ret, count = 0, threads = cpus > 0 ? (int)(cpus < MAX_THREADS ? cpus : MAX_THREADS) : 1;
	int exit_code = PEARLRIG_EXIT_OK;
	double t0;

	memset(&ev, 0, sizeof(ev));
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
			if (cli_parse_int("evaluate", "--threads", optarg, 1, MAX_THREADS, &threads))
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
			ev.quiet = true;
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
	if (strcmp(cfg->lights.driver, "sim") || strcmp(cfg->camera.driver, "sim") ||
	    strcmp(cfg->feeder.driver, "sim")) {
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

	ev.g = g;
	ev.perturb = &perturb;
	ev.seed = seed;
	ev.count = count;
	ev.slot_count = threads + 1; /* every thread busy and one pearl being captured */
	ev.slots = calloc((size_t)ev.slot_count, sizeof(*ev.slots));
	ev.queue = calloc((size_t)ev.slot_count, sizeof(int));
	ev.free_slots = calloc((size_t)ev.slot_count, sizeof(int));
	ev.rows = calloc((size_t)count, sizeof(*ev.rows));
	if (!ev.slots || !ev.queue || !ev.free_slots || !ev.rows) {
		cli_error("evaluate", "out of memory for %d pearls", count);
		exit_code = PEARLRIG_EXIT_INTERNAL;
		goto out_free;
	}
	for (int i = 0; i < ev.slot_count; i++)
		ev.free_slots[ev.free_len++] = i;
	pthread_mutex_init(&ev.lock, NULL);
	pthread_cond_init(&ev.ready, NULL);
	pthread_cond_init(&ev.freed, NULL);
	fprintf(stderr, "pearlrig evaluate: %s: %d pearls, seed %llu, %d grading threads, bank "
		"%d tables (%d built), grade table %s\n", cfg->path, count,
		(unsigned long long)seed, threads, g->bank.count, g->tables_built, g->table_path);

	t0 = now_s();
	ret = run(&ev, &rig, threads, &hardware, err, sizeof(err));
	rig_close(&rig); /* lights off */
	rig_opened = false;
	if (ret) {
		cli_error("evaluate", "%s", err);
		exit_code = hardware ? PEARLRIG_EXIT_HARDWARE : PEARLRIG_EXIT_INTERNAL;
	}
	if (signals_stop_requested)
		fprintf(stderr, "pearlrig evaluate: stopped by a signal; scoring the pearls so far\n");
	report(&ev, &perturb, threads, now_s() - t0, json, perturb_text[0] ? perturb_text : "none");
	pthread_cond_destroy(&ev.freed);
	pthread_cond_destroy(&ev.ready);
	pthread_mutex_destroy(&ev.lock);
out_free:
	if (rig_opened)
		rig_close(&rig);
	if (ev.slots)
		for (int i = 0; i < ev.slot_count; i++)
			for (int k = 0; k < RIG_MAX_STEPS; k++)
				image_free(&ev.slots[i].frames[k].rgb);
	free(ev.slots);
	free(ev.queue);
	free(ev.free_slots);
	free(ev.rows);
	grader_close(g);
	free(cfg);
	return exit_code;
}
