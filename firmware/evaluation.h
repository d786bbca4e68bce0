/* The simulated rig's population run, pearlrig evaluate's core: capture the pearls of a fresh
 * population one at a time (rig_capture is sequential, as on a real rig) while a pool of
 * threads grades the captured ones, one pearl per thread (pearl_fit is single-threaded), and
 * grade each pearl's sim truth with the same table. optimize measures its plan's grain κ
 * with it (evaluation_kappa). */
#ifndef PEARLRIG_EVALUATION_H
#define PEARLRIG_EVALUATION_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "grader.h"
#include "station.h"

#define EVALUATION_MAX_THREADS 64

/* One pearl: [0] the truth's class, [1] the grade's (graded pearls only). */
struct evaluation_row {
	bool done;              /* this pearl went through (captured, or failed capture) */
	bool captured, graded;
	char status[32];        /* fit status, "capture" for a capture failure */
	char reason[320];
	uint64_t pearl_id;
	int grade[2], luster[2], surface[2], shape[2], body[2], overtone[2]; /* truth, graded */
	double size_mm[2];
	double err_diameter_mm, err_aragonite_nm, err_ln_m, err_blemish;
	double roughness_m[2], ln_m_stderr, grain; /* truth, fitted; the truth's grain control */
	double diameter_mm_stderr, aragonite_nm_stderr; /* the fit's, of err_diameter_mm, _aragonite_nm */
	double grain_tilt_rad, shape_tilt_rad;    /* the fit's */
	double roughness_fit_m; /* the fit's m before the grain's broadening is taken out */
	double kappa;   /* the grain broadening's κ the truth implies (NAN: none), below */
	double axis_ratio[2], axis_out_of_plane_deg[2]; /* truth, fitted (1 and 0: a sphere) */
	double taper[2];                           /* truth, fitted (0: not a drop) */
	double seconds, confidence;
};

/* κ over the pearls: its rms (the correction takes κ², so the rms is the κ that leaves ln m
 * unbiased on average) and its standard deviation (the spread one pearl's has); n the pearls
 * with grain enough to tell whose fit explained the frames. */
struct evaluation_kappa {
	int n;
	double rms, sd;
};

/* Capture and grade count pearls from the rig's (simulated) feeder into rows[count] (zeroed by
 * the caller), on threads grading threads (1..EVALUATION_MAX_THREADS); seed seeds the
 * perturbations. Stops early, the rows so far filled, on a stop signal (signals.h). quiet: no
 * line per pearl on stderr. On failure a message in err and *hardware whether the rig failed;
 * a pearl whose capture fails is a row, not a failure. */
int evaluation_run(const struct grader *g, struct rig *rig, const struct grader_perturb *perturb,
		   uint64_t seed, int count, int threads, bool quiet, struct evaluation_row *rows,
		   bool *hardware, char *err, size_t err_len);

struct evaluation_kappa evaluation_kappa(const struct evaluation_row *rows, int count);

/* One parameter's errors against the truth over its reported stderrs, z = error / stderr, over
 * the graded pearls with a finite error and a stderr > 0: their rms (1 where the stderrs
 * hold) and how many |z| > 2 (4.6 % of a normal's). */
struct evaluation_z {
	int n;
	double rms;
	int over_2;
};

/* The parameters whose z evaluation_calibration takes, and their names (as the rows' err_
 * fields and the report's lines have them) */
enum evaluation_z_param { EVALUATION_Z_LN_M, EVALUATION_Z_DIAMETER_MM, EVALUATION_Z_ARAGONITE_NM,
			  EVALUATION_Z_COUNT };
extern const char *const evaluation_z_name[EVALUATION_Z_COUNT];

/* Whether the uncertainties the grader reports hold, over the graded pearls: z of ln m, the
 * diameter and the aragonite thickness; and the mean grade confidence against the share
 * graded exactly (equal where the confidence holds). */
struct evaluation_calibration {
	struct evaluation_z z[EVALUATION_Z_COUNT];
	int graded;
	double confidence_mean, exact_share;
};

struct evaluation_calibration evaluation_calibration(const struct evaluation_row *rows,
						     int count);

/* Grading threads by default: the online CPUs, 1..EVALUATION_MAX_THREADS. */
int evaluation_default_threads(void);

#endif
