/* The results store: schema, one row per pearl, WAL mode, integrity, a newer schema refused,
 * schema 1 migrated to 2 with every row kept. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include "../core/test_util.h"

#include <sqlite3.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "store.h"

static char dir[64], db_path[128];
static char err[1024];

static int setup(void **state)
{
	(void)state;
	strcpy(dir, "/tmp/pearlrig-store-XXXXXX");
	if (!mkdtemp(dir))
		return -1;
	snprintf(db_path, sizeof(db_path), "%s/t.db", dir);
	return 0;
}

static int teardown(void **state)
{
	char cmd[128];

	(void)state;
	snprintf(cmd, sizeof(cmd), "rm -rf '%s'", dir);
	return system(cmd);
}

static void reset_db(void)
{
	char p[160];

	unlink(db_path);
	snprintf(p, sizeof(p), "%s-wal", db_path);
	unlink(p);
	snprintf(p, sizeof(p), "%s-shm", db_path);
	unlink(p);
}

static long query_long(const char *sql)
{
	sqlite3 *db;
	sqlite3_stmt *st;
	long v = -1;

	assert_int_equal(sqlite3_open_v2(db_path, &db, SQLITE_OPEN_READONLY, NULL), SQLITE_OK);
	assert_int_equal(sqlite3_prepare_v2(db, sql, -1, &st, NULL), SQLITE_OK);
	if (sqlite3_step(st) == SQLITE_ROW)
		v = sqlite3_column_int64(st, 0);
	sqlite3_finalize(st);
	sqlite3_close(db);
	return v;
}

static void test_schema_and_rows(void **state)
{
	struct store *s;
	struct store_check c;
	int64_t run, row;
	struct store_pearl p = { .seq = 1, .status = STORE_DONE, .pearl_id = 11, .bin = 0,
				 .measured = true, .diameter_mm = 8.1, .major_mm = 8.2,
				 .minor_mm = 8.0, .roundness = 0.98, .shape = "round",
				 .lab = { 90, 1, 5 }, .highlight_fraction = 0.02,
				 .sharpness = 0.5, .truth_diameter_mm = 8.05,
				 .frames_json = "[\"a.png\"]" };

	(void)state;
	reset_db();
	assert_int_equal(store_open(&s, db_path, err, sizeof(err)), 0);
	assert_int_equal(store_begin_run(s, "rig.ini", "ring:3000", "test", &run, err,
					 sizeof(err)), 0);
	for (int i = 1; i <= 5; i++) {
		p.seq = i;
		p.status = i == 3 ? STORE_FAILED : i == 5 ? STORE_ABANDONED : STORE_DONE;
		p.measured = p.status == STORE_DONE;
		p.reason = p.measured ? NULL : "grab timed out";
		p.truth_diameter_mm = NAN;
		assert_int_equal(store_add_pearl(s, run, &p, &row, err, sizeof(err)), 0);
		assert_int_equal(row, i);
	}
	/* the same seq twice in a run is refused and rolled back */
	assert_int_equal(store_add_pearl(s, run, &p, &row, err, sizeof(err)), -EIO);
	assert_non_null(strstr(err, db_path));
	assert_int_equal(store_end_run(s, run, "4 done", err, sizeof(err)), 0);
	/* readable while the writer holds it open (WAL) */
	assert_int_equal(query_long("SELECT count(*) FROM pearls"), 5);
	store_close(s);

	assert_int_equal(store_check(db_path, &c, err, sizeof(err)), 0);
	assert_string_equal(c.integrity, "ok");
	assert_string_equal(c.journal_mode, "wal");
	assert_int_equal(c.schema_version, STORE_SCHEMA_VERSION);
	assert_int_equal(c.runs, 1);
	assert_int_equal(c.pearls, 5);
	assert_int_equal(query_long("SELECT count(*) FROM pearls WHERE status = 'done'"), 3);
	assert_int_equal(query_long("SELECT count(*) FROM pearls WHERE status = 'failed' AND "
				    "reason = 'grab timed out' AND diameter_mm IS NULL"), 1);
	assert_int_equal(query_long("SELECT count(*) FROM pearls WHERE shape = 'round' AND "
				    "frames = '[\"a.png\"]' AND pearl_id = 11"), 3);
	assert_int_equal(query_long("SELECT count(*) FROM runs WHERE finished IS NOT NULL"), 1);

	/* reopening keeps the rows and adds a run */
	assert_int_equal(store_open(&s, db_path, err, sizeof(err)), 0);
	assert_int_equal(store_begin_run(s, "rig.ini", "", "test", &run, err, sizeof(err)), 0);
	assert_int_equal(run, 2);
	store_close(s);
	assert_int_equal(query_long("SELECT count(*) FROM pearls"), 5);
}

static void test_status_check_constraint(void **state)
{
	sqlite3 *db;
	struct store *s;
	int64_t run;

	(void)state;
	reset_db();
	assert_int_equal(store_open(&s, db_path, err, sizeof(err)), 0);
	assert_int_equal(store_begin_run(s, "r", "p", "v", &run, err, sizeof(err)), 0);
	store_close(s);
	assert_int_equal(sqlite3_open(db_path, &db), SQLITE_OK);
	assert_int_not_equal(sqlite3_exec(db, "INSERT INTO pearls (run_id, seq, status) VALUES "
					  "(1, 1, 'great')", NULL, NULL, NULL), SQLITE_OK);
	assert_int_equal(sqlite3_exec(db, "INSERT INTO pearls (run_id, seq, status) VALUES "
				      "(1, 1, 'ungradable')", NULL, NULL, NULL), SQLITE_OK);
	sqlite3_close(db);
}

static void test_newer_schema_refused(void **state)
{
	sqlite3 *db;
	struct store *s;
	char sql[64];

	(void)state;
	reset_db();
	assert_int_equal(sqlite3_open(db_path, &db), SQLITE_OK);
	snprintf(sql, sizeof(sql), "PRAGMA user_version = %d", STORE_SCHEMA_VERSION + 1);
	assert_int_equal(sqlite3_exec(db, sql, NULL, NULL, NULL), SQLITE_OK);
	sqlite3_close(db);
	assert_int_equal(store_open(&s, db_path, err, sizeof(err)), -EPROTO);
	assert_null(s);
	assert_non_null(strstr(err, "newer"));
	assert_non_null(strstr(err, db_path));
}

static void test_not_a_database(void **state)
{
	struct store *s;
	FILE *f;

	(void)state;
	reset_db();
	f = fopen(db_path, "w");
	assert_non_null(f);
	fputs("this is not sqlite, just long enough text to have a header........\n", f);
	fclose(f);
	assert_int_equal(store_open(&s, db_path, err, sizeof(err)), -EIO);
	assert_non_null(strstr(err, db_path));
	assert_int_equal(store_open(&s, "/nonexistent/dir/x.db", err, sizeof(err)), -EIO);
	assert_non_null(strstr(err, "/nonexistent/dir/x.db"));
}

/* A database as pearlrig 0.5 wrote it (schema 1, verbatim), with rows, is migrated to schema
 * 2 in place when opened: every row and run kept, the grade columns NULL in the old rows, and
 * a graded pearl stored in the new ones. */
static void test_migrate_v1_keeps_rows(void **state)
{
	static const char v1_sql[] =
		"CREATE TABLE runs (id INTEGER PRIMARY KEY,"
		" started TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),"
		" rig_config TEXT NOT NULL, plan TEXT NOT NULL, software_version TEXT NOT NULL,"
		" finished TEXT, summary TEXT);"
		"CREATE TABLE pearls (id INTEGER PRIMARY KEY,"
		" run_id INTEGER NOT NULL REFERENCES runs(id), seq INTEGER NOT NULL,"
		" status TEXT NOT NULL CHECK (status IN ('done', 'failed', 'ungradable', 'abandoned')),"
		" reason TEXT, pearl_id INTEGER, bin INTEGER,"
		" diameter_mm REAL, major_mm REAL, minor_mm REAL, roundness REAL, shape TEXT,"
		" L REAL, a REAL, b REAL, highlight_fraction REAL, sharpness REAL,"
		" truth_diameter_mm REAL, frames TEXT NOT NULL DEFAULT '[]',"
		" created TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),"
		" UNIQUE (run_id, seq));"
		"CREATE INDEX pearls_by_status ON pearls(status);"
		"INSERT INTO runs (rig_config, plan, software_version) VALUES ('r.ini', 'ring:3000',"
		" 'pearlrig 0.5 (schema 1)');"
		"INSERT INTO pearls (run_id, seq, status, diameter_mm, shape) VALUES"
		" (1, 1, 'done', 7.25, 'round'), (1, 2, 'failed', NULL, NULL),"
		" (1, 3, 'done', 8.5, 'oval');"
		"PRAGMA user_version = 1;";
	struct store_pearl p = { .seq = 4, .status = STORE_DONE, .pearl_id = 4, .bin = 0,
				 .measured = true, .diameter_mm = 7.9, .shape = "round",
				 .truth_diameter_mm = NAN, .graded = true, .grade_ok = true,
				 .grade = "AA", .size_mm = 7.5, .luster = "very-good",
				 .surface = "clean", .body_colour = "white", .overtone = "rose",
				 .grade_confidence = 0.93, .fit_diameter_mm = 7.91,
				 .fit_aragonite_nm = 352, .fit_roughness_m = 0.08,
				 .fit_blemish_density_per_mm2 = 0.004, .fit_reduced_chi2 = 1.1,
				 .grading_json = "{\"status\":\"graded\"}" };
	struct store_check c;
	struct store *s;
	sqlite3 *db;
	int64_t row;

	(void)state;
	reset_db();
	assert_int_equal(sqlite3_open(db_path, &db), SQLITE_OK);
	assert_int_equal(sqlite3_exec(db, v1_sql, NULL, NULL, NULL), SQLITE_OK);
	sqlite3_close(db);

	assert_int_equal(store_open(&s, db_path, err, sizeof(err)), 0);
	assert_int_equal(query_long("PRAGMA user_version"), 2);
	assert_int_equal(query_long("SELECT count(*) FROM pearls"), 3);
	assert_int_equal(query_long("SELECT count(*) FROM runs"), 1);
	assert_int_equal(query_long("SELECT count(*) FROM pearls WHERE diameter_mm = 7.25 AND "
				    "shape = 'round' AND grade IS NULL AND grade_status IS NULL"),
			 1);
	/* the old run goes on: seq 4 in run 1, graded */
	assert_int_equal(store_add_pearl(s, 1, &p, &row, err, sizeof(err)), 0);
	assert_int_equal(row, 4);
	/* an ungradable verdict keeps its reason and no classes */
	p.seq = 5;
	p.grade_ok = false;
	p.grade_reason = "high-residual: reduced chi-square 9.1 > 4";
	assert_int_equal(store_add_pearl(s, 1, &p, &row, err, sizeof(err)), 0);
	store_close(s);
	assert_int_equal(query_long("SELECT count(*) FROM pearls WHERE seq = 4 AND "
				    "grade_status = 'graded' AND grade = 'AA' AND size_mm = 7.5 AND "
				    "luster = 'very-good' AND overtone = 'rose' AND "
				    "fit_aragonite_nm = 352 AND grading LIKE '%graded%'"), 1);
	assert_int_equal(query_long("SELECT count(*) FROM pearls WHERE seq = 5 AND "
				    "grade_status = 'ungradable' AND grade IS NULL AND "
				    "luster IS NULL AND grade_reason LIKE 'high-residual%' AND "
				    "fit_roughness_m = 0.08"), 1);
	assert_int_equal(query_long("SELECT count(*) FROM pearls WHERE grade_status IS NULL"), 3);

	/* reopening a migrated database changes nothing */
	assert_int_equal(store_open(&s, db_path, err, sizeof(err)), 0);
	store_close(s);
	assert_int_equal(store_check(db_path, &c, err, sizeof(err)), 0);
	assert_string_equal(c.integrity, "ok");
	assert_int_equal(c.schema_version, 2);
	assert_int_equal(c.pearls, 5);
	/* the grade status is constrained like the pearl status */
	assert_int_equal(sqlite3_open(db_path, &db), SQLITE_OK);
	assert_int_not_equal(sqlite3_exec(db, "UPDATE pearls SET grade_status = 'maybe' WHERE "
					  "seq = 1", NULL, NULL, NULL), SQLITE_OK);
	sqlite3_close(db);
}

/* A new database gets the same columns the migration adds (one path for both). */
static void test_new_database_has_grade_columns(void **state)
{
	struct store_pearl p = { .seq = 1, .status = STORE_UNGRADABLE, .bin = 1,
				 .truth_diameter_mm = NAN, .graded = true, .grade_ok = false,
				 .grade_reason = "no-pearl", .fit_diameter_mm = NAN,
				 .fit_aragonite_nm = NAN, .fit_roughness_m = NAN,
				 .fit_blemish_density_per_mm2 = NAN, .fit_reduced_chi2 = NAN };
	struct store *s;
	int64_t run, row;

	(void)state;
	reset_db();
	assert_int_equal(store_open(&s, db_path, err, sizeof(err)), 0);
	assert_int_equal(store_begin_run(s, "r", "p", "v", &run, err, sizeof(err)), 0);
	assert_int_equal(store_add_pearl(s, run, &p, &row, err, sizeof(err)), 0);
	/* a pearl the grader never saw leaves every grade column NULL */
	p.seq = 2;
	p.graded = false;
	assert_int_equal(store_add_pearl(s, run, &p, &row, err, sizeof(err)), 0);
	store_close(s);
	assert_int_equal(query_long("PRAGMA user_version"), STORE_SCHEMA_VERSION);
	assert_int_equal(query_long("SELECT count(*) FROM pearls WHERE seq = 1 AND "
				    "grade_status = 'ungradable' AND grade_reason = 'no-pearl' AND "
				    "fit_diameter_mm IS NULL"), 1);
	assert_int_equal(query_long("SELECT count(*) FROM pearls WHERE seq = 2 AND "
				    "grade_status IS NULL AND grade_reason IS NULL"), 1);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_schema_and_rows),
		cmocka_unit_test(test_status_check_constraint),
		cmocka_unit_test(test_newer_schema_refused),
		cmocka_unit_test(test_not_a_database),
		cmocka_unit_test(test_migrate_v1_keeps_rows),
		cmocka_unit_test(test_new_database_has_grade_columns),
	};

	return cmocka_run_group_tests(tests, setup, teardown);
}
