/* The whole inspection cycle on the simulated rig, as issue #5 asks: simulated pearls per
 * second at 640 × 480 with the four patterns of config/sim.ini, on both cores, and the median
 * latency of each stage. A first run warms the nacre-table cache; the second is reported. */
#include <stdio.h>
#include <stdlib.h>
#include <unistd.h>

#include "cli.h"
#include "station.h"

#define PEARLS 40

static int run_once(const struct rig_config *cfg, const char *db, const char *cache_dir,
		    struct station_summary *sum)
{
	struct station_options opt = {
		.count = PEARLS, .db_path = db, .frames_dir = "", .cache_dir = cache_dir,
		.version = "bench", .out = NULL, .progress = NULL,
	};
	FILE *null = fopen("/dev/null", "w");
	int status;

	opt.out = opt.progress = null;
	unlink(db);
	status = station_run(cfg, &opt, sum);
	fclose(null);
	unlink(db);
	return status;
}

int main(void)
{
	struct rig_config *cfg;
	struct station_summary sum;
	char db[] = "/tmp/pearlrig-bench-station.db";
	char cache_buf[4096];
	const char *cache_dir = cli_cache_dir(cache_buf, sizeof(cache_buf));

	if (station_load_config("bench_station", "config/sim.ini", &cfg))
		return 1;
	if (run_once(cfg, db, cache_dir, &sum) || run_once(cfg, db, cache_dir, &sum)) {
		fprintf(stderr, "bench_station: the run failed: %s\n", sum.end_reason);
		free(cfg);
		return 1;
	}
	printf("station: config/sim.ini (640 x 480, %d plan steps, measure only: no grading), "
	       "%d simulated pearls, warm tables\n", cfg->step_count, PEARLS);
	printf("  whole cycle                            %8.2f pearls/s  (%d done, %d failed)\n",
	       (sum.done + sum.failed) / sum.seconds, sum.done, sum.failed);
	for (int s = 0; s < STATION_STAGES; s++)
		printf("  %-8s                       median %8.2f ms  (max %.2f)\n",
		       station_stage_name(s), sum.stage_median_ms[s], sum.stage_max_ms[s]);
	free(cfg);
	return 0;
}
