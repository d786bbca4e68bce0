/* pearlrig inspect: run the station; and the hidden pearlrig db-check, which the whole-rig
 * tests use to look into a results database. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli.h"
#include "commands.h"
#include "signals.h"
#include "station.h"
#include "store.h"

#define PEARLRIG_SOFTWARE_VERSION "pearlrig 0.6 (schema 2)"

static const char inspect_usage[] =
	"Usage: pearlrig inspect --rig FILE [--count N] [--db FILE] [--save-frames DIR]\n"
	"                        [--no-grade]\n"
	"\n"
	"Inspects pearls: for each pearl the feeder brings, every step of the rig's plan (set the\n"
	"lights to the pattern, settle, expose, grab), then the pearl is measured: its outline\n"
	"(diameter, shape) in the measuring step's frame — the backlit silhouette, dark on\n"
	"bright, when the plan has one ([plan] measure), else the first step — and its colour\n"
	"and highlights in the first front-lit step's (the measuring step's without a\n"
	"silhouette). It is then graded as `pearlrig grade` grades (analysis-by-synthesis against\n"
	"the grade table, [grading] in the rig config); an ungradable pearl is stored as such,\n"
	"with the reason. It is stored in the database (one transaction per pearl) and only then\n"
	"reported on stdout as one JSON line (with the grading); it is ejected to bin 0 (done)\n"
	"or bin 1 (failed, ungradable, abandoned).\n"
	"\n"
	"  --rig FILE         the rig configuration (config/sim.ini: the simulated rig)\n"
	"  --count N          inspect N pearls (default: until the feeder is empty)\n"
	"  --db FILE          the results database (default: the config's [storage] db, else\n"
	"                     pearlrig.db in the working directory)\n"
	"  --save-frames DIR  save every frame as PNG in DIR (paths in the JSON and database)\n"
	"  --no-grade         measure and store only (no fit, no grade)\n"
	"\n"
	"Progress and a summary (pearls done/failed, time, pearls/s, stage latencies) go to\n"
	"stderr. SIGINT/SIGTERM finish or abandon the pearl in the rig, switch the lights off and\n"
	"exit 0. A grab that times out is retried ([station] retries), then the pearl is stored\n"
	"as failed and the run goes on; a camera that vanishes ends the run with exit 3.\n"
	"Exit: 0 done, 1 the store failed, 2 bad options/config/database, 3 hardware fault.\n";

int cmd_inspect(int argc, char **argv)
{
	enum { O_RIG = 256, O_COUNT, O_DB, O_FRAMES, O_NO_GRADE };
	static const struct option longopts[] = {
		{ "rig", required_argument, NULL, O_RIG },
		{ "count", required_argument, NULL, O_COUNT },
		{ "db", required_argument, NULL, O_DB },
		{ "save-frames", required_argument, NULL, O_FRAMES },
		{ "no-grade", no_argument, NULL, O_NO_GRADE },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	struct station_options opt = { .out = stdout, .progress = stderr,
				       .version = PEARLRIG_SOFTWARE_VERSION, .grade = true };
	struct station_summary sum;
	struct rig_config *cfg;
	const char *rig_path = NULL;
	char cache_buf[4096];
	int c, ret, total;

	optind = 1;
	while ((c = cli_getopt("inspect", argc, argv, ":h", longopts)) != -1) {
		switch (c) {
		case 'h':
			fputs(inspect_usage, stdout);
			return PEARLRIG_EXIT_OK;
		case O_RIG:
			rig_path = optarg;
			break;
		case O_COUNT:
			if (cli_parse_int("inspect", "--count", optarg, 1, 100000000, &opt.count))
				return PEARLRIG_EXIT_BAD_INPUT;
			break;
		case O_DB:
			opt.db_path = optarg;
			break;
		case O_FRAMES:
			if (!*optarg) {
				cli_error("inspect", "--save-frames: an empty directory name");
				return PEARLRIG_EXIT_BAD_INPUT;
			}
			opt.frames_dir = optarg;
			break;
		case O_NO_GRADE:
			opt.grade = false;
			break;
		default:
			return PEARLRIG_EXIT_BAD_INPUT;
		}
	}
	if (optind < argc) {
		cli_error("inspect", "unexpected argument '%s' (see --help)", argv[optind]);
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	if (!rig_path) {
		cli_error("inspect", "--rig FILE is required (see --help)");
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	ret = station_load_config("inspect", rig_path, &cfg);
	if (ret)
		return ret;
	if (signals_install()) {
		cli_error("inspect", "cannot install signal handlers: %s", strerror(errno));
		free(cfg);
		return PEARLRIG_EXIT_INTERNAL;
	}
	opt.cache_dir = cli_cache_dir(cache_buf, sizeof(cache_buf));
	ret = station_run(cfg, &opt, &sum);

	total = sum.done + sum.failed + sum.ungradable + sum.abandoned;
	if (sum.run_id) {
		fprintf(stderr, "pearlrig inspect: run %lld: %d pearls in %.2f s (%.2f pearls/s): "
			"%d done, %d failed, %d ungradable, %d abandoned\n", (long long)sum.run_id,
			total, sum.seconds, sum.seconds > 0 ? total / sum.seconds : 0.0, sum.done,
			sum.failed, sum.ungradable, sum.abandoned);
		fprintf(stderr, "pearlrig inspect: stage median (max) ms:");
		for (int s = 0; s < STATION_STAGES; s++)
			fprintf(stderr, " %s %.1f (%.1f)", station_stage_name(s),
				sum.stage_median_ms[s], sum.stage_max_ms[s]);
		fputc('\n', stderr);
	}
	if (sum.stopped)
		fprintf(stderr, "pearlrig inspect: stopped by %s; lights off, camera stopped\n",
			signals_stop_requested == SIGINT ? "SIGINT" : "SIGTERM");
	else if (sum.camera_vanished)
		fprintf(stderr, "pearlrig inspect: the run ended: %s; lights off\n", sum.end_reason);
	else if (sum.end_reason[0])
		fprintf(stderr, "pearlrig inspect: the run ended: %s\n", sum.end_reason);
	free(cfg);
	return ret;
}

static const char db_check_usage[] =
	"Usage: pearlrig db-check FILE [--list]\n"
	"\n"
	"Opens a results database read-only and prints PRAGMA integrity_check, the journal mode,\n"
	"the schema version and row counts; --list also prints every pearl as 'RUN SEQ STATUS'.\n"
	"Exit 0 when the integrity check says ok, 1 when not, 2 when it cannot be opened.\n";

static void print_row(void *ctx, int64_t run_id, int seq, const char *status)
{
	(void)ctx;
	printf("%lld %d %s\n", (long long)run_id, seq, status);
}

int cmd_db_check(int argc, char **argv)
{
	struct store_check check;
	char err[1024];
	const char *path = NULL;
	int list = 0;

	for (int i = 1; i < argc; i++) {
		if (!strcmp(argv[i], "--help") || !strcmp(argv[i], "-h")) {
			fputs(db_check_usage, stdout);
			return PEARLRIG_EXIT_OK;
		} else if (!strcmp(argv[i], "--list")) {
			list = 1;
		} else if (!path && argv[i][0] != '-') {
			path = argv[i];
		} else {
			cli_error("db-check", "unexpected argument '%s' (see --help)", argv[i]);
			return PEARLRIG_EXIT_BAD_INPUT;
		}
	}
	if (!path) {
		cli_error("db-check", "FILE is required (see --help)");
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	if (store_check(path, &check, err, sizeof(err))) {
		cli_error("db-check", "%s", err);
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	printf("integrity %s\njournal_mode %s\nschema %d\nruns %ld\npearls %ld\n",
	       check.integrity, check.journal_mode, check.schema_version, check.runs,
	       check.pearls);
	if (list && store_list(path, print_row, NULL, err, sizeof(err))) {
		cli_error("db-check", "%s", err);
		return PEARLRIG_EXIT_FAILED;
	}
	return strcmp(check.integrity, "ok") ? PEARLRIG_EXIT_FAILED : PEARLRIG_EXIT_OK;
}
