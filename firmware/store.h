/* The results store: SQLite in WAL mode, one transaction per pearl.
 *
 *   runs   (id, started, rig_config, plan, software_version, finished, summary)
 *   pearls (id, run_id, seq, status in done|failed|ungradable|abandoned, reason, pearl_id,
 *           bin, diameter_mm, major_mm, minor_mm, roundness, shape, L, a, b,
 *           highlight_fraction, sharpness, truth_diameter_mm, frames (JSON array), created,
 *           and since schema 2 the grade (issue 6): grade_status in graded|ungradable,
 *           grade, grade_reason, size_mm, luster, surface, body_colour, overtone,
 *           grade_confidence, fit_diameter_mm, fit_aragonite_nm, fit_roughness_m,
 *           fit_blemish_density_per_mm2, fit_reduced_chi2, grading (the grader's JSON))
 *
 * The schema version is PRAGMA user_version; a database written by a newer Pearlrig is
 * refused, an older one is migrated in place when opened (one transaction: version 1 gains
 * the grade columns, NULL in its rows; every row is kept). synchronous=FULL: a pearl's COMMIT has reached the disk (WAL fsynced) before it is
 * reported, so a reported pearl survives a power cut, not only kill -9 (NORMAL would lose
 * the last commits on power loss; one fsync per pearl costs well under the cycle time). */
#ifndef PEARLRIG_STORE_H
#define PEARLRIG_STORE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define STORE_SCHEMA_VERSION 2
#define STORE_SCHEMA_VERSION_TEXT "2" /* the same, for SQL text */
#define STORE_BUSY_TIMEOUT_MS 5000

enum store_status {
	STORE_DONE,
	STORE_FAILED,      /* the rig could not capture it (timeouts, garbage frames) */
	STORE_UNGRADABLE,  /* captured, but no single whole pearl was found */
	STORE_ABANDONED,   /* the run was stopped while it was in the rig */
};

const char *store_status_name(enum store_status status);

struct store_pearl {
	int seq;                 /* 1, 2, ... within the run */
	enum store_status status;
	const char *reason;      /* NULL for done */
	uint64_t pearl_id;       /* the feeder's id (0 = unknown) */
	int bin;                 /* where it was ejected (-1 = not yet) */
	bool measured;           /* the measurement fields are valid */
	double diameter_mm, major_mm, minor_mm, roundness;
	const char *shape;
	double lab[3];
	double highlight_fraction, sharpness;
	double truth_diameter_mm; /* NAN when the feeder is not simulated */
	const char *frames_json; /* NULL = "[]" */
	/* the grade (schema 2): every field below is stored only when graded is true */
	bool graded;             /* the grader ran: a grade or an ungradable verdict */
	bool grade_ok;           /* grade_status "graded" (else "ungradable") */
	const char *grade;       /* the overall grade's name (NULL when ungradable) */
	const char *grade_reason; /* why ungradable (NULL when graded) */
	double size_mm;
	const char *luster, *surface, *body_colour, *overtone;
	double grade_confidence; /* [0, 1] */
	double fit_diameter_mm, fit_aragonite_nm, fit_roughness_m, fit_blemish_density_per_mm2;
	double fit_reduced_chi2; /* NAN when the fit did not run */
	const char *grading_json; /* the grader's whole result as one JSON object (NULL: none) */
};

struct store;

/* Open or create the database at path (schema created if missing). Returns 0; -EPROTO for a
 * database of a newer schema version; -EIO for anything else; message "path: what" in err. */
int store_open(struct store **store, const char *path, char *err, size_t err_len);
void store_close(struct store *store);

/* Record a run. Returns 0 or -EIO (message in err). */
int store_begin_run(struct store *store, const char *rig_config, const char *plan,
		    const char *software_version, int64_t *run_id, char *err, size_t err_len);
/* One pearl, in its own transaction: when this returns 0 the row is committed. */
int store_add_pearl(struct store *store, int64_t run_id, const struct store_pearl *pearl,
		    int64_t *row_id, char *err, size_t err_len);
/* Mark the run finished with a short summary text. */
int store_end_run(struct store *store, int64_t run_id, const char *summary, char *err,
		  size_t err_len);

/* Open path read-only and report: integrity_check's first line ("ok"), the journal mode,
 * the schema version and the row counts. Returns 0 or -EIO. */
struct store_check {
	char integrity[256];
	char journal_mode[16];
	int schema_version;
	long runs, pearls;
};
int store_check(const char *path, struct store_check *check, char *err, size_t err_len);

/* Call fn for every pearl row (run_id, seq, status), in id order. */
int store_list(const char *path, void (*fn)(void *ctx, int64_t run_id, int seq,
					   const char *status), void *ctx, char *err,
	       size_t err_len);

#endif
