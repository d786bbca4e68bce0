/* The results store (store.h): prepared statements, one BEGIN IMMEDIATE ... COMMIT per pearl. */
#include "store.h"

#include <errno.h>
#include <math.h>
#include <sqlite3.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

struct store {
	sqlite3 *db;
	char path[1024];
	sqlite3_stmt *begin, *commit, *rollback, *insert_pearl, *insert_run, *end_run;
};

static const char *const status_names[] = {
	[STORE_DONE] = "done",
	[STORE_FAILED] = "failed",
	[STORE_UNGRADABLE] = "ungradable",
	[STORE_ABANDONED] = "abandoned",
};

const char *store_status_name(enum store_status status)
{
	return (unsigned)status < 4 ? status_names[status] : "?";
}

static const char schema_sql[] =
	"CREATE TABLE IF NOT EXISTS runs ("
	" id INTEGER PRIMARY KEY,"
	" started TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),"
	" rig_config TEXT NOT NULL,"
	" plan TEXT NOT NULL,"
	" software_version TEXT NOT NULL,"
	" finished TEXT,"
	" summary TEXT);"
	"CREATE TABLE IF NOT EXISTS pearls ("
	" id INTEGER PRIMARY KEY,"
	" run_id INTEGER NOT NULL REFERENCES runs(id),"
	" seq INTEGER NOT NULL,"
	" status TEXT NOT NULL CHECK (status IN ('done', 'failed', 'ungradable', 'abandoned')),"
	" reason TEXT,"
	" pearl_id INTEGER,"
	" bin INTEGER,"
	" diameter_mm REAL, major_mm REAL, minor_mm REAL, roundness REAL, shape TEXT,"
	" L REAL, a REAL, b REAL, highlight_fraction REAL, sharpness REAL,"
	" truth_diameter_mm REAL,"
	" frames TEXT NOT NULL DEFAULT '[]',"
	" created TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),"
	" UNIQUE (run_id, seq));"
	"CREATE INDEX IF NOT EXISTS pearls_by_status ON pearls(status);";

/* Schema 1 -> 2: the grade (issue 6). ADD COLUMN keeps every row (NULL in the new columns). */
static const char migrate_2_sql[] =
	"ALTER TABLE pearls ADD COLUMN grade_status TEXT"
	" CHECK (grade_status IN ('graded', 'ungradable'));"
	"ALTER TABLE pearls ADD COLUMN grade TEXT;"
	"ALTER TABLE pearls ADD COLUMN grade_reason TEXT;"
	"ALTER TABLE pearls ADD COLUMN size_mm REAL;"
	"ALTER TABLE pearls ADD COLUMN luster TEXT;"
	"ALTER TABLE pearls ADD COLUMN surface TEXT;"
	"ALTER TABLE pearls ADD COLUMN body_colour TEXT;"
	"ALTER TABLE pearls ADD COLUMN overtone TEXT;"
	"ALTER TABLE pearls ADD COLUMN grade_confidence REAL;"
	"ALTER TABLE pearls ADD COLUMN fit_diameter_mm REAL;"
	"ALTER TABLE pearls ADD COLUMN fit_aragonite_nm REAL;"
	"ALTER TABLE pearls ADD COLUMN fit_roughness_m REAL;"
	"ALTER TABLE pearls ADD COLUMN fit_blemish_density_per_mm2 REAL;"
	"ALTER TABLE pearls ADD COLUMN fit_reduced_chi2 REAL;"
	"ALTER TABLE pearls ADD COLUMN grading TEXT;"
	"CREATE INDEX IF NOT EXISTS pearls_by_grade ON pearls(grade);";

static int db_fail(struct store *s, int rc, const char *what, char *err, size_t err_len)
{
	snprintf(err, err_len, "%s: %s: %s", s->path, what,
		 s->db ? sqlite3_errmsg(s->db) : sqlite3_errstr(rc));
	return -EIO;
}

static int exec(struct store *s, const char *sql, const char *what, char *err, size_t err_len)
{
	char *msg = NULL;
	int rc = sqlite3_exec(s->db, sql, NULL, NULL, &msg);

	if (rc != SQLITE_OK) {
		snprintf(err, err_len, "%s: %s: %s", s->path, what, msg ? msg : sqlite3_errstr(rc));
		sqlite3_free(msg);
		return -EIO;
	}
	return 0;
}

static int pragma_int(sqlite3 *db, const char *sql, int *out)
{
	sqlite3_stmt *st;
	int rc = sqlite3_prepare_v2(db, sql, -1, &st, NULL);

	if (rc != SQLITE_OK)
		return rc;
	rc = sqlite3_step(st);
	if (rc == SQLITE_ROW)
		*out = sqlite3_column_int(st, 0);
	sqlite3_finalize(st);
	return rc == SQLITE_ROW ? SQLITE_OK : rc;
}

static int prepare(struct store *s, const char *sql, sqlite3_stmt **st, char *err, size_t len)
{
	int rc = sqlite3_prepare_v3(s->db, sql, -1, SQLITE_PREPARE_PERSISTENT, st, NULL);

	return rc == SQLITE_OK ? 0 : db_fail(s, rc, "prepare", err, len);
}

/* Bring the schema from its version to STORE_SCHEMA_VERSION in one transaction; the version
 * is read again inside it, so two processes opening an old database at once migrate it
 * once. A new database gets schema 1 and then every migration, the path an old one takes. */
static int migrate(struct store *s, char *err, size_t err_len)
{
	char *msg = NULL;
	int version = 0, rc;

	rc = sqlite3_exec(s->db, "BEGIN IMMEDIATE", NULL, NULL, &msg);
	if (rc != SQLITE_OK)
		goto out_fail;
	rc = pragma_int(s->db, "PRAGMA user_version", &version);
	if (rc != SQLITE_OK)
		goto out_rollback;
	if (version < 1) {
		rc = sqlite3_exec(s->db, schema_sql, NULL, NULL, &msg);
		if (rc != SQLITE_OK)
			goto out_rollback;
		version = 1;
	}
	if (version < 2) {
		rc = sqlite3_exec(s->db, migrate_2_sql, NULL, NULL, &msg);
		if (rc != SQLITE_OK)
			goto out_rollback;
		version = 2;
	}
	rc = sqlite3_exec(s->db, "PRAGMA user_version = " STORE_SCHEMA_VERSION_TEXT "; COMMIT",
			  NULL, NULL, &msg);
	if (rc != SQLITE_OK)
		goto out_rollback;
	return 0;
out_rollback:
	sqlite3_exec(s->db, "ROLLBACK", NULL, NULL, NULL);
out_fail:
	snprintf(err, err_len, "%s: cannot %s the schema (version %d to %d): %s", s->path,
		 version ? "migrate" : "create", version, STORE_SCHEMA_VERSION,
		 msg ? msg : sqlite3_errmsg(s->db));
	sqlite3_free(msg);
	return -EIO;
}

int store_open(struct store **out, const char *path, char *err, size_t err_len)
{
	struct store *s = calloc(1, sizeof(*s));
	int rc, version = 0, ret;
	char mode[16] = "";
	sqlite3_stmt *st;

	*out = NULL;
	if (!s) {
		snprintf(err, err_len, "%s: out of memory", path);
		return -ENOMEM;
	}
	snprintf(s->path, sizeof(s->path), "%s", path);
	rc = sqlite3_open_v2(path, &s->db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE, NULL);
	if (rc != SQLITE_OK) {
		ret = db_fail(s, rc, "cannot open the database", err, err_len);
		goto out_close;
	}
	sqlite3_extended_result_codes(s->db, 1);
	sqlite3_busy_timeout(s->db, STORE_BUSY_TIMEOUT_MS);
	rc = pragma_int(s->db, "PRAGMA user_version", &version);
	if (rc != SQLITE_OK) {
		ret = db_fail(s, rc, "not a Pearlrig database", err, err_len);
		goto out_close;
	}
	if (version > STORE_SCHEMA_VERSION) {
		snprintf(err, err_len, "%s: schema version %d is newer than this pearlrig's (%d); "
			 "use a newer pearlrig or another --db", path, version,
			 STORE_SCHEMA_VERSION);
		ret = -EPROTO;
		goto out_close;
	}
	/* WAL: readers never block the station, and a commit is one append to the log */
	rc = sqlite3_prepare_v2(s->db, "PRAGMA journal_mode=WAL", -1, &st, NULL);
	if (rc == SQLITE_OK && sqlite3_step(st) == SQLITE_ROW)
		snprintf(mode, sizeof(mode), "%s", (const char *)sqlite3_column_text(st, 0));
	if (rc == SQLITE_OK)
		sqlite3_finalize(st);
	if (strcasecmp(mode, "wal")) {
		ret = db_fail(s, rc, "cannot switch to WAL mode", err, err_len);
		goto out_close;
	}
	ret = exec(s, "PRAGMA synchronous=FULL; PRAGMA foreign_keys=ON;", "pragmas", err,
		   err_len);
	if (ret)
		goto out_close;
	if (version < STORE_SCHEMA_VERSION) {
		ret = migrate(s, err, err_len);
		if (ret)
			goto out_close;
	}
	if ((ret = prepare(s, "BEGIN IMMEDIATE", &s->begin, err, err_len)) ||
	    (ret = prepare(s, "COMMIT", &s->commit, err, err_len)) ||
	    (ret = prepare(s, "ROLLBACK", &s->rollback, err, err_len)) ||
	    (ret = prepare(s, "INSERT INTO runs (rig_config, plan, software_version) "
			   "VALUES (?, ?, ?)", &s->insert_run, err, err_len)) ||
	    (ret = prepare(s, "UPDATE runs SET finished = strftime('%Y-%m-%dT%H:%M:%fZ', 'now'),"
			   " summary = ? WHERE id = ?", &s->end_run, err, err_len)) ||
	    (ret = prepare(s, "INSERT INTO pearls (run_id, seq, status, reason, pearl_id, bin,"
			   " diameter_mm, major_mm, minor_mm, roundness, shape, L, a, b,"
			   " highlight_fraction, sharpness, truth_diameter_mm, frames,"
			   " grade_status, grade, grade_reason, size_mm, luster, surface,"
			   " body_colour, overtone, grade_confidence, fit_diameter_mm,"
			   " fit_aragonite_nm, fit_roughness_m, fit_blemish_density_per_mm2,"
			   " fit_reduced_chi2, grading)"
			   " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?,"
			   " ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
			   &s->insert_pearl, err, err_len)))
		goto out_close;
	*out = s;
	return 0;
out_close:
	store_close(s);
	return ret;
}

void store_close(struct store *s)
{
	if (!s)
		return;
	sqlite3_finalize(s->begin);
	sqlite3_finalize(s->commit);
	sqlite3_finalize(s->rollback);
	sqlite3_finalize(s->insert_run);
	sqlite3_finalize(s->end_run);
	sqlite3_finalize(s->insert_pearl);
	sqlite3_close(s->db);
	free(s);
}

/* Run a statement with no result rows, then reset it. */
static int step_done(sqlite3_stmt *st)
{
	int rc = sqlite3_step(st);

	sqlite3_reset(st);
	sqlite3_clear_bindings(st);
	return rc == SQLITE_DONE ? SQLITE_OK : rc;
}

int store_begin_run(struct store *s, const char *rig_config, const char *plan,
		    const char *software_version, int64_t *run_id, char *err, size_t err_len)
{
	int rc;

	sqlite3_bind_text(s->insert_run, 1, rig_config, -1, SQLITE_TRANSIENT);
	sqlite3_bind_text(s->insert_run, 2, plan, -1, SQLITE_TRANSIENT);
	sqlite3_bind_text(s->insert_run, 3, software_version, -1, SQLITE_TRANSIENT);
	rc = step_done(s->insert_run);
	if (rc != SQLITE_OK)
		return db_fail(s, rc, "cannot record the run", err, err_len);
	*run_id = sqlite3_last_insert_rowid(s->db);
	return 0;
}

static void bind_real(sqlite3_stmt *st, int i, bool valid, double v)
{
	if (valid && isfinite(v))
		sqlite3_bind_double(st, i, v);
	else
		sqlite3_bind_null(st, i);
}

static void bind_text(sqlite3_stmt *st, int i, const char *text)
{
	if (text)
		sqlite3_bind_text(st, i, text, -1, SQLITE_TRANSIENT);
	else
		sqlite3_bind_null(st, i);
}

int store_add_pearl(struct store *s, int64_t run_id, const struct store_pearl *p,
		    int64_t *row_id, char *err, size_t err_len)
{
	sqlite3_stmt *st = s->insert_pearl;
	bool m = p->measured;
	int rc;

	rc = step_done(s->begin);
	if (rc != SQLITE_OK)
		return db_fail(s, rc, "BEGIN", err, err_len);
	sqlite3_bind_int64(st, 1, run_id);
	sqlite3_bind_int(st, 2, p->seq);
	sqlite3_bind_text(st, 3, store_status_name(p->status), -1, SQLITE_STATIC);
	if (p->reason)
		sqlite3_bind_text(st, 4, p->reason, -1, SQLITE_TRANSIENT);
	if (p->pearl_id)
		sqlite3_bind_int64(st, 5, (sqlite3_int64)p->pearl_id);
	if (p->bin >= 0)
		sqlite3_bind_int(st, 6, p->bin);
	bind_real(st, 7, m, p->diameter_mm);
	bind_real(st, 8, m, p->major_mm);
	bind_real(st, 9, m, p->minor_mm);
	bind_real(st, 10, m, p->roundness);
	if (m && p->shape)
		sqlite3_bind_text(st, 11, p->shape, -1, SQLITE_TRANSIENT);
	bind_real(st, 12, m, p->lab[0]);
	bind_real(st, 13, m, p->lab[1]);
	bind_real(st, 14, m, p->lab[2]);
	bind_real(st, 15, m, p->highlight_fraction);
	bind_real(st, 16, m, p->sharpness);
	bind_real(st, 17, true, p->truth_diameter_mm);
	sqlite3_bind_text(st, 18, p->frames_json ? p->frames_json : "[]", -1, SQLITE_TRANSIENT);
	if (p->graded) {
		sqlite3_bind_text(st, 19, p->grade_ok ? "graded" : "ungradable", -1, SQLITE_STATIC);
		bind_text(st, 20, p->grade_ok ? p->grade : NULL);
		bind_text(st, 21, p->grade_ok ? NULL : p->grade_reason);
		bind_real(st, 22, p->grade_ok, p->size_mm);
		bind_text(st, 23, p->grade_ok ? p->luster : NULL);
		bind_text(st, 24, p->grade_ok ? p->surface : NULL);
		bind_text(st, 25, p->grade_ok ? p->body_colour : NULL);
		bind_text(st, 26, p->grade_ok ? p->overtone : NULL);
		bind_real(st, 27, p->grade_ok, p->grade_confidence);
		bind_real(st, 28, true, p->fit_diameter_mm);
		bind_real(st, 29, true, p->fit_aragonite_nm);
		bind_real(st, 30, true, p->fit_roughness_m);
		bind_real(st, 31, true, p->fit_blemish_density_per_mm2);
		bind_real(st, 32, true, p->fit_reduced_chi2);
		bind_text(st, 33, p->grading_json);
	}
	rc = step_done(st);
	if (rc != SQLITE_OK)
		goto out_rollback;
	if (row_id)
		*row_id = sqlite3_last_insert_rowid(s->db);
	rc = step_done(s->commit);
	if (rc != SQLITE_OK)
		goto out_rollback;
	return 0;
out_rollback:
	db_fail(s, rc, "cannot store the pearl", err, err_len);
	if (!sqlite3_get_autocommit(s->db))
		step_done(s->rollback);
	return -EIO;
}

int store_end_run(struct store *s, int64_t run_id, const char *summary, char *err,
		  size_t err_len)
{
	int rc;

	sqlite3_bind_text(s->end_run, 1, summary, -1, SQLITE_TRANSIENT);
	sqlite3_bind_int64(s->end_run, 2, run_id);
	rc = step_done(s->end_run);
	return rc == SQLITE_OK ? 0 : db_fail(s, rc, "cannot finish the run", err, err_len);
}

static int open_ro(const char *path, sqlite3 **db, char *err, size_t err_len)
{
	int rc = sqlite3_open_v2(path, db, SQLITE_OPEN_READONLY, NULL);

	if (rc != SQLITE_OK) {
		snprintf(err, err_len, "%s: %s", path, *db ? sqlite3_errmsg(*db) : sqlite3_errstr(rc));
		sqlite3_close(*db);
		*db = NULL;
		return -EIO;
	}
	sqlite3_busy_timeout(*db, STORE_BUSY_TIMEOUT_MS);
	return 0;
}

static int query_text(sqlite3 *db, const char *sql, char *out, size_t len)
{
	sqlite3_stmt *st;
	int rc = sqlite3_prepare_v2(db, sql, -1, &st, NULL);

	if (rc != SQLITE_OK)
		return rc;
	rc = sqlite3_step(st);
	if (rc == SQLITE_ROW)
		snprintf(out, len, "%s", (const char *)sqlite3_column_text(st, 0));
	sqlite3_finalize(st);
	return rc == SQLITE_ROW ? SQLITE_OK : rc;
}

int store_check(const char *path, struct store_check *c, char *err, size_t err_len)
{
	sqlite3 *db = NULL;
	char n[32];
	int ret;

	memset(c, 0, sizeof(*c));
	ret = open_ro(path, &db, err, err_len);
	if (ret)
		return ret;
	if (query_text(db, "PRAGMA integrity_check", c->integrity, sizeof(c->integrity)) ||
	    query_text(db, "PRAGMA journal_mode", c->journal_mode, sizeof(c->journal_mode)) ||
	    pragma_int(db, "PRAGMA user_version", &c->schema_version) ||
	    query_text(db, "SELECT count(*) FROM runs", n, sizeof(n))) {
		snprintf(err, err_len, "%s: %s", path, sqlite3_errmsg(db));
		ret = -EIO;
		goto out_close;
	}
	c->runs = atol(n);
	if (query_text(db, "SELECT count(*) FROM pearls", n, sizeof(n))) {
		snprintf(err, err_len, "%s: %s", path, sqlite3_errmsg(db));
		ret = -EIO;
		goto out_close;
	}
	c->pearls = atol(n);
out_close:
	sqlite3_close(db);
	return ret;
}

int store_list(const char *path, void (*fn)(void *ctx, int64_t run_id, int seq,
					   const char *status), void *ctx, char *err,
	       size_t err_len)
{
	sqlite3 *db = NULL;
	sqlite3_stmt *st;
	int ret, rc;

	ret = open_ro(path, &db, err, err_len);
	if (ret)
		return ret;
	rc = sqlite3_prepare_v2(db, "SELECT run_id, seq, status FROM pearls ORDER BY id", -1, &st,
				NULL);
	if (rc != SQLITE_OK)
		goto out_fail;
	while ((rc = sqlite3_step(st)) == SQLITE_ROW)
		fn(ctx, sqlite3_column_int64(st, 0), sqlite3_column_int(st, 1),
		   (const char *)sqlite3_column_text(st, 2));
	sqlite3_finalize(st);
	if (rc == SQLITE_DONE)
		goto out_close;
out_fail:
	snprintf(err, err_len, "%s: %s", path, sqlite3_errmsg(db));
	ret = -EIO;
out_close:
	sqlite3_close(db);
	return ret;
}
