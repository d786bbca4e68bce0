/* The simulated rig's population run (evaluation.h). */
#include "evaluation.h"

#include <errno.h>
#include <math.h>
#include <omp.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "signals.h"
#include "vision.h"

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
	pthread_mutex_t lock;
	pthread_cond_t ready, freed;
	struct evaluation_row *rows;
};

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
 * 0.02 rad) and its roughness at the resolution κ is for (full_res: the full-resolution
 * refit's, never on JPEG frames, whose κ is JPEG's, pearl_fit_grain_kappa; a pearl whose
 * grain is too slight to refit says little of κ); NAN otherwise. */
#define KAPPA_MIN_TILT_RAD 0.02

static double implied_kappa(const struct pearl_fit_result *fit, double m_true, bool full_res)
{
	double mf = fit->roughness_fit_m, st = fit->grain_tilt_rad;

	if ((fit->status != FIT_OK && fit->status != FIT_NOT_IDENTIFIABLE) || !(mf > 0) ||
	    !(st >= KAPPA_MIN_TILT_RAD) || !(m_true > 0) ||
	    fit->roughness_full_res != (full_res && !fit->jpeg_frames))
		return NAN;
	return sqrt(fmax(0, mf * mf - m_true * m_true) / 2) / st;
}

/* A spheroid's axis ratio, a drop's taper and the angle of its axis out of the image plane of
 * a camera at camera_mm (1, 0 and 0 for a sphere or a baroque pearl). */
static void axis_of(const struct render_pearl *p, const double camera_mm[3], double *ratio,
		    double *taper, double *out_of_plane_deg)
{
	double view[3], n = 0, d = 0;

	*ratio = 1;
	*taper = p->shape == RENDER_SHAPE_DROP ? p->taper : 0;
	*out_of_plane_deg = 0;
	if (p->shape != RENDER_SHAPE_OVAL && p->shape != RENDER_SHAPE_BUTTON &&
	    p->shape != RENDER_SHAPE_DROP)
		return;
	for (int k = 0; k < 3; k++) {
		view[k] = camera_mm[k] - p->position_mm[k];
		n += view[k] * view[k];
	}
	for (int k = 0; k < 3; k++)
		d += p->orientation[k][2] * view[k] / sqrt(n);
	*ratio = p->axis_ratio;
	*out_of_plane_deg = asin(fmin(1, fabs(d))) * 180 / M_PI;
}

static void grade_one(struct eval *ev, struct eval_slot *slot, struct grader_result *res)
{
	const struct grader *g = ev->g;
	const struct grade_table *t = &g->table;
	struct evaluation_row *row = &ev->rows[slot->index];
	struct image *imgs[RIG_MAX_STEPS];
	const struct image *cimgs[RIG_MAX_STEPS];
	struct grade_inputs truth_in;
	struct grade_result truth_grade;
	int n = g->cfg->step_count, ret;
	/* each frame's JPEG compression error, from the JPEG the perturbation made */
	struct jpeg_error jpeg[RIG_MAX_STEPS];
	const struct jpeg_error *cjpeg[RIG_MAX_STEPS];

	memset(jpeg, 0, sizeof(jpeg));
	row->kappa = NAN; /* until the fit says otherwise */
	for (int i = 0; i < n; i++) {
		imgs[i] = &slot->frames[i].rgb;
		cimgs[i] = imgs[i];
		cjpeg[i] = &jpeg[i];
	}
	ret = grader_perturb_apply_jpeg(g, ev->perturb, imgs, n, ev->seed, (uint64_t)slot->index,
					jpeg);
	if (!ret)
		ret = grader_truth_inputs(g, &slot->truth, &truth_in);
	if (!ret) {
		ret = grader_grade_frames_jpeg(g, cimgs,
					       ev->perturb->jpeg_quality > 0 ? cjpeg : NULL, n,
					       ev->perturb->jpeg_quality > 0 ?
						       GRADER_SOURCE_8BIT :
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
	for (int i = 0; i < n; i++)
		jpeg_error_free(&jpeg[i]);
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
	axis_of(&slot->truth.pearl, g->rig.camera.position_mm, &row->axis_ratio[0],
		&row->taper[0], &row->axis_out_of_plane_deg[0]);
	axis_of(&res->fit.pearl, g->rig.camera.position_mm, &row->axis_ratio[1], &row->taper[1],
		&row->axis_out_of_plane_deg[1]);
	row->roughness_fit_m = res->fit.roughness_fit_m;
	row->grain_tilt_rad = res->fit.grain_tilt_rad;
	if (strcmp(res->status_name, "fit-error"))
		row->kappa = implied_kappa(&res->fit, truth_in.roughness_m,
					   g->fit_options.grain_full_res);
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
	row->diameter_mm_stderr = res->fit.param[FIT_DIAMETER_MM].stderr_;
	row->aragonite_nm_stderr = res->fit.param[FIT_ARAGONITE_NM].stderr_;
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
		struct evaluation_row *row;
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
		if (!ev->quiet) {
			const struct grade_table *t = &ev->g->table;

			if (row->graded)
				fprintf(stderr, "pearl %d/%d (id %llu): %s, truth %s, luster %s/%s "
					"(m %.4f / %.4f, stderr of ln m %.3f; grain %.2f, tilt %.3f rad, "
					"smooth part %.3f rad; m before the grain's part %.4f, "
					"kappa implied %.2f), surface %s/%s, shape %s/%s (axis ratio "
					"%.2f / %.2f, taper %.2f / %.2f, %.0f / %.0f deg out of the "
					"image plane), diameter error %+.4f ± %.4f mm, aragonite "
					"error %+.2f ± %.2f nm, confidence %.2f, %.2f s\n",
					slot->index + 1, ev->count, (unsigned long long)row->pearl_id,
					t->grade[row->grade[1]].name, t->grade[row->grade[0]].name,
					t->luster[row->luster[1]].name, t->luster[row->luster[0]].name,
					row->roughness_m[1], row->roughness_m[0], row->ln_m_stderr,
					row->grain, row->grain_tilt_rad, row->shape_tilt_rad,
					row->roughness_fit_m, row->kappa,
					t->surface[row->surface[1]].name, t->surface[row->surface[0]].name,
					vision_shape_name((enum pearl_shape_class)row->shape[1]),
					vision_shape_name((enum pearl_shape_class)row->shape[0]),
					row->axis_ratio[1], row->axis_ratio[0], fabs(row->taper[1]),
					fabs(row->taper[0]), row->axis_out_of_plane_deg[1],
					row->axis_out_of_plane_deg[0], row->err_diameter_mm,
					row->diameter_mm_stderr, row->err_aragonite_nm,
					row->aragonite_nm_stderr, row->confidence, row->seconds);
			else if (row->captured)
				fprintf(stderr, "pearl %d/%d (id %llu): ungradable (%s), truth %s "
					"(%s, axis ratio %.2f, taper %.2f, %.0f deg out of the image "
					"plane; m %.4f, "
					"grain %.2f; fit: m before the grain's part %.4f, "
					"tilt %.3f rad, kappa implied %.2f), %.2f s\n",
					slot->index + 1, ev->count, (unsigned long long)row->pearl_id,
					row->reason, t->grade[row->grade[0]].name,
					vision_shape_name((enum pearl_shape_class)row->shape[0]),
					row->axis_ratio[0], fabs(row->taper[0]),
					row->axis_out_of_plane_deg[0], row->roughness_m[0],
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

static int run(struct eval *ev, struct rig *rig, int threads, bool *hardware, char *err,
	       size_t err_len)
{
	const struct rig_config *cfg = ev->g->cfg;
	pthread_t tid[EVALUATION_MAX_THREADS];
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
		struct evaluation_row *row = &ev->rows[i];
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

int evaluation_run(const struct grader *g, struct rig *rig, const struct grader_perturb *perturb,
		   uint64_t seed, int count, int threads, bool quiet, struct evaluation_row *rows,
		   bool *hardware, char *err, size_t err_len)
{
	struct eval ev;
	int ret;

	if (threads < 1 || threads > EVALUATION_MAX_THREADS) {
		snprintf(err, err_len, "%d grading threads: use 1..%d", threads,
			 EVALUATION_MAX_THREADS);
		return -EINVAL;
	}
	memset(&ev, 0, sizeof(ev));
	ev.g = g;
	ev.perturb = perturb;
	ev.seed = seed;
	ev.count = count;
	ev.quiet = quiet;
	ev.rows = rows;
	ev.slot_count = threads + 1; /* every thread busy and one pearl being captured */
	ev.slots = calloc((size_t)ev.slot_count, sizeof(*ev.slots));
	ev.queue = calloc((size_t)ev.slot_count, sizeof(int));
	ev.free_slots = calloc((size_t)ev.slot_count, sizeof(int));
	*hardware = false;
	if (!ev.slots || !ev.queue || !ev.free_slots) {
		snprintf(err, err_len, "out of memory for %d grading threads", threads);
		ret = -ENOMEM;
		goto out;
	}
	for (int i = 0; i < ev.slot_count; i++)
		ev.free_slots[ev.free_len++] = i;
	pthread_mutex_init(&ev.lock, NULL);
	pthread_cond_init(&ev.ready, NULL);
	pthread_cond_init(&ev.freed, NULL);
	ret = run(&ev, rig, threads, hardware, err, err_len);
	pthread_cond_destroy(&ev.freed);
	pthread_cond_destroy(&ev.ready);
	pthread_mutex_destroy(&ev.lock);
out:
	if (ev.slots)
		for (int i = 0; i < ev.slot_count; i++)
			for (int k = 0; k < RIG_MAX_STEPS; k++)
				image_free(&ev.slots[i].frames[k].rgb);
	free(ev.slots);
	free(ev.queue);
	free(ev.free_slots);
	return ret;
}

struct evaluation_kappa evaluation_kappa(const struct evaluation_row *rows, int n)
{
	struct evaluation_kappa ks = { 0, NAN, NAN };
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

const char *const evaluation_z_name[EVALUATION_Z_COUNT] = { "ln_m", "diameter_mm",
							    "aragonite_nm" };

struct evaluation_calibration evaluation_calibration(const struct evaluation_row *rows, int n)
{
	struct evaluation_calibration c = { .confidence_mean = NAN, .exact_share = NAN };
	double sum2[EVALUATION_Z_COUNT] = { 0 }, conf = 0;
	int exact = 0;

	for (int i = 0; i < n; i++) {
		const struct evaluation_row *r = &rows[i];
		const double err[EVALUATION_Z_COUNT] = { r->err_ln_m, r->err_diameter_mm,
							 r->err_aragonite_nm };
		const double sd[EVALUATION_Z_COUNT] = { r->ln_m_stderr, r->diameter_mm_stderr,
							r->aragonite_nm_stderr };

		if (!r->done || !r->graded)
			continue;
		c.graded++;
		conf += r->confidence;
		exact += r->grade[0] == r->grade[1];
		for (int q = 0; q < EVALUATION_Z_COUNT; q++) {
			double z;

			if (!isfinite(err[q]) || !(sd[q] > 0) || !isfinite(sd[q]))
				continue;
			z = err[q] / sd[q];
			sum2[q] += z * z;
			c.z[q].over_2 += fabs(z) > 2;
			c.z[q].n++;
		}
	}
	for (int q = 0; q < EVALUATION_Z_COUNT; q++)
		c.z[q].rms = c.z[q].n > 0 ? sqrt(sum2[q] / c.z[q].n) : NAN;
	if (c.graded > 0) {
		c.confidence_mean = conf / c.graded;
		c.exact_share = (double)exact / c.graded;
	}
	return c;
}

int evaluation_default_threads(void)
{
	long cpus = sysconf(_SC_NPROCESSORS_ONLN);

	return cpus < 1 ? 1 : cpus > EVALUATION_MAX_THREADS ? EVALUATION_MAX_THREADS : (int)cpus;
}
