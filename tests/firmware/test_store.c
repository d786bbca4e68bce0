/* The results store: schema, one row per pearl, WAL mode, integrity, a newer schema refused. */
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

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_schema_and_rows),
		cmocka_unit_test(test_status_check_constraint),
		cmocka_unit_test(test_newer_schema_refused),
		cmocka_unit_test(test_not_a_database),
	};

	return cmocka_run_group_tests(tests, setup, teardown);
}
